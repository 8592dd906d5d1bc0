//! Windows of a frame: their intrinsics, the warp that cuts them, and the passes that
//! run the network on them (the first on the whole frame, the later ones on its centre).

use super::*;

/// A square window of a frame that the network reads, resampled to its input size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Left edge, frame pixels (pixel `u` spans `u - 0.5 .. u + 0.5`, so the frame's
    /// left edge is at -0.5).
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Side, frame pixels.
    pub side: f64,
}

impl Window {
    /// The square round a whole `w x h` frame, centred (the shorter side padded).
    pub fn full((w, h): (usize, usize)) -> Self {
        let side = w.max(h) as f64;
        Self { x0: (w as f64 - side) / 2.0 - 0.5, y0: (h as f64 - side) / 2.0 - 0.5, side }
    }

    /// The square on the projection of the camera point `c` (mm) with intrinsics
    /// `[fx, fy, cx, cy]`, of side `factor` times the size an object of `extent` mm
    /// appears at that depth (at least 16 px): a window that does not depend on the
    /// object's orientation, only on where its centre is.
    pub fn on_centre(c: [f64; 3], extent: f64, k: [f64; 4], factor: f64) -> Self {
        let z = c[2].max(1.0);
        let (u, v) = (k[0] * c[0] / z + k[2], k[1] * c[1] / z + k[3]);
        let side = (factor * extent * k[0] / z).max(16.0);
        Self { x0: u - side / 2.0, y0: v - side / 2.0, side }
    }

    /// The intrinsics `[fx, fy, cx, cy]` of this window resampled to `size x size`, from
    /// the frame's (pixel centres at integers in both).
    pub fn intrinsics(&self, k: [f64; 4], size: usize) -> [f32; 4] {
        let s = self.side / size as f64;
        [(k[0] / s) as f32, (k[1] / s) as f32, ((k[2] - self.x0) / s - 0.5) as f32, ((k[3] - self.y0) / s - 0.5) as f32]
    }
}

/// The rotation taking the camera's optical axis onto the ray through the middle of a
/// `size x size` window with intrinsics `[fx, fy, cx, cy]` (the shortest such rotation).
/// The network predicts rotations relative to it (allocentric, as if the camera looked
/// straight at the window), since a window does not show where in the frame it lies:
/// the same view of the tool in a corner of the frame and in its middle belongs to
/// rotations up to 30 degrees apart. The model-to-camera rotation is `ray * R_net`.
pub fn window_ray(k: [f32; 4], size: usize) -> [[f64; 3]; 3] {
    let m = size as f64 / 2.0 - 0.5;
    let d = [(m - f64::from(k[2])) / f64::from(k[0]), (m - f64::from(k[3])) / f64::from(k[1]), 1.0];
    let n = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
    let d = d.map(|x| x / n);
    // Axis z x d = (-d_y, d_x, 0), angle acos(d_z); Rodrigues with the unnormalised axis.
    let (ax, ay) = (-d[1], d[0]);
    let c = d[2];
    let s2 = ax * ax + ay * ay;
    if s2 < 1e-18 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let f = (1.0 - c) / s2;
    [[1.0 - f * ay * ay, f * ax * ay, ay], [f * ax * ay, 1.0 - f * ax * ax, -ax], [-ay, ax, c]]
}

pub(super) fn matmul3(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|q| a[i][q] * b[q][j]).sum()))
}

/// Resamples a window of an interleaved RGB frame of `w0 x h0` to the network's planar
/// input in [0, 1] at `size x size`, the frame first rotated by `angle` radians about the
/// frame pixel `centre` (positive turns `+u` towards `+v`, as [`rotate_pose`] turns the
/// camera's `+x` towards `+y`). Each output pixel averages `n x n` bilinear taps, `n` the
/// window's reduction rounded up (so a 5x reduction does not alias); what comes from
/// outside the frame is black.
pub fn warp_frame(
    rgb: &[u8],
    (w0, h0): (usize, usize),
    win: Window,
    size: usize,
    centre: (f64, f64),
    angle: f64,
) -> Vec<f32> {
    let plane = size * size;
    let mut out = vec![0f32; 3 * plane];
    let scale = win.side / size as f64;
    let taps = (scale.ceil() as usize).clamp(1, 6);
    let (s, c) = angle.sin_cos();
    let px = |x: i64, y: i64| -> [f32; 3] {
        if x < 0 || y < 0 || x >= w0 as i64 || y >= h0 as i64 {
            [0.0; 3]
        } else {
            let i = (y as usize * w0 + x as usize) * 3;
            match rgb.get(i..i + 3) {
                Some(p) => [f32::from(p[0]), f32::from(p[1]), f32::from(p[2])],
                None => [0.0; 3],
            }
        }
    };
    let norm = 1.0 / (255.0 * (taps * taps) as f32);
    // Where tap (tx, ty) of output pixel (x, y) samples the frame: the integer part and
    // the fraction of each coordinate.
    let at = |x: usize, y: usize, tx: usize, ty: usize| {
        // The tap's position in the (rotated) frame, pixel-centre coordinates.
        let fx = x as f64 + (tx as f64 + 0.5) / taps as f64;
        let fy = y as f64 + (ty as f64 + 0.5) / taps as f64;
        let (u, v) = (win.x0 + fx * scale - centre.0, win.y0 + fy * scale - centre.1);
        // The inverse rotation finds where its content came from.
        let (su, sv) = (c * u + s * v + centre.0, -s * u + c * v + centre.1);
        let (fu, fv) = (su.floor(), sv.floor());
        (fu as i64, (su - fu) as f32, fv as i64, (sv - fv) as f32)
    };
    // Unrotated (inference), a tap's column depends on x and tx alone and its row on y
    // and ty: both tables are read off `at` itself, so the values are the same bits.
    type Taps = Vec<(i64, f32)>;
    let (cols, rows): (Taps, Taps) = if angle == 0.0 {
        (
            (0..size * taps).map(|i| at(i / taps, 0, i % taps, 0)).map(|a| (a.0, a.1)).collect(),
            (0..size * taps).map(|i| at(0, i / taps, 0, i % taps)).map(|a| (a.2, a.3)).collect(),
        )
    } else {
        (Vec::new(), Vec::new())
    };
    let tap = |x: usize, y: usize, tx: usize, ty: usize| match (cols.get(x * taps + tx), rows.get(y * taps + ty)) {
        (Some(&(iu, au)), Some(&(iv, av))) => (iu, au, iv, av),
        _ => at(x, y, tx, ty),
    };
    for y in 0..size {
        for x in 0..size {
            let mut acc = [0f32; 3];
            for ty in 0..taps {
                for tx in 0..taps {
                    let (iu, au, iv, av) = tap(x, y, tx, ty);
                    let (p00, p10, p01, p11) = (px(iu, iv), px(iu + 1, iv), px(iu, iv + 1), px(iu + 1, iv + 1));
                    for ch in 0..3 {
                        let top = p00[ch] * (1.0 - au) + p10[ch] * au;
                        let bottom = p01[ch] * (1.0 - au) + p11[ch] * au;
                        acc[ch] += top * (1.0 - av) + bottom * av;
                    }
                }
            }
            for ch in 0..3 {
                out[ch * plane + y * size + x] = acc[ch] * norm;
            }
        }
    }
    out
}

/// The pose `(R, t)` (model to camera) seen by a camera rolled by `-angle` about its
/// optical axis: the pose that matches a frame rotated by `angle` with [`warp_frame`]
/// (exact for square pixels, `fx = fy`).
pub fn rotate_pose(r: [[f64; 3]; 3], t: [f64; 3], angle: f64) -> ([[f64; 3]; 3], [f64; 3]) {
    let (s, c) = angle.sin_cos();
    let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let mut r2 = [[0.0; 3]; 3];
    let mut t2 = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            r2[i][j] = (0..3).map(|k| rz[i][k] * r[k][j]).sum();
        }
        t2[i] = (0..3).map(|k| rz[i][k] * t[k]).sum();
    }
    (r2, t2)
}

/// The window of the second pass: on the centre the first pass's translation head puts the object at, this
/// many times the size the object's extent appears at its depth ([`Window::on_centre`];
/// the middle of the training windows' range).
pub const WINDOW_FACTOR: f64 = 1.3;
/// The range of the training windows' factor, uniform.
pub const WINDOW_FACTORS: std::ops::Range<f64> = 1.0..1.6;

impl PoseNet {
    /// The tool's pose in an interleaved RGB frame of `w0 x h0` pixels with intrinsics
    /// `[fx, fy, cx, cy]`: the network on the whole frame, then `passes - 1` times on
    /// the window on the centre the last pass found (see the module notes). The same as
    /// [`PoseCpu::estimate`], which the commands use (faster for one frame on a CPU).
    pub fn estimate(&self, cfg: &PoseConfig, (rgb, size, k): super::Photo, passes: usize, device: &Device) -> Pose {
        let s = cfg.input[0];
        estimate_with(cfg, rgb, size, k, passes, |x| {
            self.forward(Tensor::<4>::from_data(TensorData::new(x, [1, 3, s, s]), device))
        })
    }
}

/// How many places the first pass offers the later passes ([`PoseCpu::first_pass`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Starts {
    /// At most this many (1: the best cell alone, as [`PoseNet::estimate`] does).
    pub n: usize,
    /// Each this many frame pixels at least from those before it, where the cells put
    /// the object's centre.
    pub sep_px: f64,
}

impl Starts {
    /// The best cell alone.
    pub const ONE: Self = Self { n: 1, sep_px: 0.0 };
}

/// What the first pass, on the whole frame, reads ([`PoseCpu::first_pass`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FirstPass {
    /// The pose of the best cell (the keypoints' rotation on the translation head's
    /// centre): the estimate where there is one pass.
    pub pose: Pose,
    /// Where the later passes may start: the object's centre (camera frame, mm) at the
    /// cells of highest objectness, [`Starts::sep_px`] apart in the frame, best first;
    /// the first is `pose`'s. Never empty.
    pub starts: Vec<[f64; 3]>,
}

/// The network (`forward`, on planar RGB in 0..1) on the window `win` of the frame, and
/// that window's intrinsics.
pub(super) fn run_window(
    cfg: &PoseConfig,
    (rgb, size0, k): (&[u8], (usize, usize), [f64; 4]),
    win: Window,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> (PoseOutput, [f32; 4]) {
    let size = cfg.input[0];
    (forward(warp_frame(rgb, size0, win, size, (k[2], k[3]), 0.0)), win.intrinsics(k, size))
}

/// What one pass reads: the pose (the keypoints' rotation, where there is a keypoint head,
/// on the translation head's centre) and the centre (camera frame, mm) the next window
/// sits on. That is the translation head's: closer than the PnP centre, whose depth a few
/// pixels of keypoint error along a nearly straight tool throw far off.
pub(super) fn read_pass(cfg: &PoseConfig, out: &PoseOutput, kw: [f32; 4]) -> (Pose, [f64; 3]) {
    let heads = PoseNet::decode(out, 0, kw, cfg.input[0], &cfg.object);
    let centre = heads.centre(&cfg.object);
    let pose = match PoseNet::decode_keypoints(out, 0, kw, &cfg.keypoint_model()) {
        Some(kp) => kp.moved_to(centre, &cfg.object),
        None => heads,
    };
    (pose, centre)
}

/// The network's first pass on the whole frame (planar RGB windows through `forward`, as
/// [`estimate_with`]), with up to `starts.n` places to start the later passes from.
pub(super) fn first_pass_with(
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    starts: Starts,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> FirstPass {
    let (out, kw) = run_window(cfg, frame, Window::full(frame.1), forward);
    let (pose, best) = read_pass(cfg, &out, kw);
    let mut centres = vec![best];
    if starts.n > 1 {
        let k = frame.2;
        let mut cells: Vec<(f32, usize, usize, usize)> = Vec::new();
        for (l, o) in out.objectness.iter().enumerate() {
            let w = o.dims()[3];
            let v = o.clone().into_data().try_to_vec::<f32>().unwrap_or_default();
            cells.extend(v.iter().enumerate().filter(|x| x.1.is_finite()).map(|(i, &x)| (x, l, i / w, i % w)));
        }
        // Stable: among equal logits the first in the order `decode` reads them.
        cells.sort_by(|a, b| b.0.total_cmp(&a.0));
        let image = |c: &[f64; 3]| [k[0] * c[0] / c[2] + k[2], k[1] * c[1] / c[2] + k[3]];
        let mut seen = vec![image(&best)];
        for &(logit, l, row, col) in &cells {
            if centres.len() >= starts.n {
                break;
            }
            let c =
                PoseNet::decode_cell(&out, 0, kw, cfg.input[0], &cfg.object, (l, row, col), logit).centre(&cfg.object);
            if !(c[2] > 1.0 && c.iter().all(|v| v.is_finite())) {
                continue;
            }
            let u = image(&c);
            if seen.iter().all(|q| (q[0] - u[0]).hypot(q[1] - u[1]) >= starts.sep_px) {
                seen.push(u);
                centres.push(c);
            }
        }
    }
    FirstPass { pose, starts: centres }
}

/// The later passes: `passes - 1` times (at least once) the network on the window on the
/// centre the pass before found, from the start `centre`; the last pass's pose.
pub(super) fn follow_with(
    cfg: &PoseConfig,
    frame: (&[u8], (usize, usize), [f64; 4]),
    passes: usize,
    centre: [f64; 3],
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> Pose {
    let mut centre = centre;
    let mut pose = None;
    for _ in 1..passes.max(2) {
        let win = Window::on_centre(centre, cfg.object.extent(), frame.2, WINDOW_FACTOR);
        let (out, kw) = run_window(cfg, frame, win, &forward);
        let (p, c) = read_pass(cfg, &out, kw);
        (pose, centre) = (Some(p), c);
    }
    pose.expect("at least one later pass")
}

/// [`PoseNet::estimate`] with `forward` the network on one window (planar RGB in 0..1,
/// `3 x size x size`): the first pass, the later passes from its best cell, and the
/// depth pass where the config has one.
pub(super) fn estimate_with(
    cfg: &PoseConfig,
    rgb: &[u8],
    size0: (usize, usize),
    k: [f64; 4],
    passes: usize,
    forward: impl Fn(Vec<f32>) -> PoseOutput,
) -> Pose {
    let frame = (rgb, size0, k);
    let first = first_pass_with(cfg, frame, Starts::ONE, &forward);
    let pose = if passes > 1 { follow_with(cfg, frame, passes, first.starts[0], &forward) } else { first.pose };
    let Some(factor) = cfg.depth_pass else { return pose };
    let win = Window::on_centre(pose.centre(&cfg.object), cfg.object.extent(), k, factor);
    let (out, kw) = run_window(cfg, frame, win, &forward);
    // At the level the window's own size is assigned to in training: the finer
    // levels' detectors take a part of a tool seen this close for a whole one.
    let l = cfg.window_level();
    let heads = PoseNet::decode_levels(&out, 0, kw, cfg.input[0], &cfg.object, l..l + 1);
    pose.moved_to(heads.centre(&cfg.object), &cfg.object)
}
