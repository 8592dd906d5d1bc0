//! From the heads' outputs to poses: rotations, translations, [`Pose`], and the network's
//! readings of a window.

use super::*;

/// Rodrigues: axis-angle `[N, 3]` to rotation matrices `[N, 3, 3]` (differentiable; an
/// angle of 0 gives the identity).
pub fn axis_angle_to_matrix(r: Tensor<2>) -> Tensor<3> {
    let n = r.dims()[0];
    let device = r.device();
    let theta2 = r.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-12); // [N, 1]
    let theta = theta2.clone().sqrt();
    // sin(t)/t and (1 - cos t)/t^2, with their limits near 0 by a series.
    let small = theta2.clone().lower_elem(1e-6).float();
    let a = (theta.clone().sin() / theta.clone()) * small.clone().neg().add_scalar(1.0)
        + (theta2.clone().div_scalar(-6.0).add_scalar(1.0)) * small.clone();
    let b = (theta.clone().cos().neg().add_scalar(1.0) / theta2.clone()) * small.clone().neg().add_scalar(1.0)
        + (theta2.div_scalar(-24.0).add_scalar(0.5)) * small;
    let x = r.clone().slice([0..n, 0..1]);
    let y = r.clone().slice([0..n, 1..2]);
    let z = r.slice([0..n, 2..3]);
    let zero = Tensor::<2>::zeros([n, 1], &device);
    // K = [[0, -z, y], [z, 0, -x], [-y, x, 0]].
    let k = Tensor::cat(
        vec![zero.clone(), z.clone().neg(), y.clone(), z, zero.clone(), x.clone().neg(), y.neg(), x, zero],
        1,
    )
    .reshape([n, 3, 3]);
    let eye = Tensor::<2>::eye(3, &device).unsqueeze::<3>().repeat_dim(0, n);
    let k2 = k.clone().matmul(k.clone());
    eye + k * a.reshape([n, 1, 1]) + k2 * b.reshape([n, 1, 1])
}

/// The centre's camera point `[x, y, z]` (mm) from the head's `[dx, dy, z]` at a cell:
/// its pixel `(u, v) = anchor + stride (dx, dy)` at the network's input resolution,
/// `Tz = 400 exp(z) fx / focal_ref`, `Tx = (u - cx) Tz / fx`, `Ty = (v - cy) Tz / fy` with
/// the window's intrinsics `[fx, fy, cx, cy]` at that resolution. (The model's origin is
/// `centre - R centre_mm`.)
pub fn decode_translation(head: [f32; 3], anchor: [f32; 2], stride: f32, k: [f32; 4], focal_ref: f32) -> [f32; 3] {
    let u = anchor[0] + stride * head[0];
    let v = anchor[1] + stride * head[1];
    let tz = 400.0 * head[2].exp() * k[0] / focal_ref;
    [(u - k[2]) * tz / k[0], (v - k[3]) * tz / k[1], tz]
}

/// The centre of cell `(row, col)` at a level of `stride`, input pixels.
pub fn anchor(row: usize, col: usize, stride: usize) -> [f32; 2] {
    [(col as f32 + 0.5) * stride as f32 - 0.5, (row as f32 + 0.5) * stride as f32 - 0.5]
}

/// Rotation matrices `[N, 3, 3]` from the rotation head's rows `[N, C]`: axis-angle
/// when `C` is 3, the 6D parametrisation when it is 6.
pub fn rotation_matrices(r: Tensor<2>) -> Tensor<3> {
    if r.dims()[1] == 6 { six_d_to_matrix(r) } else { axis_angle_to_matrix(r) }
}

/// The 6D parametrisation `[N, 6]` to rotation matrices `[N, 3, 3]`: `a1` stands for the
/// matrix's third column (the model's z axis, the tool's handle) and `a2` for its first
/// (the model's x, the way the blade points), each offset by the identity's; `b1 = a1 /
/// |a1|` is the z column, `b2` the unit part of `a2` normal to it the x column, and
/// `b3 = b1 x b2` the y column. Zhou et al. orthonormalise the first column first; here
/// the axis that a view of the tool shows best goes first, so that the roll about the
/// handle, which only the small blade shows, cannot pull the handle's axis with it.
pub fn six_d_to_matrix(r: Tensor<2>) -> Tensor<3> {
    let n = r.dims()[0];
    let device = r.device();
    let offset =
        Tensor::<1>::from_data(TensorData::new(vec![0.0f32, 0.0, 1.0, 1.0, 0.0, 0.0], [6]), &device).reshape([1, 6]);
    let r = r + offset;
    let a1 = r.clone().slice([0..n, 0..3]);
    let a2 = r.slice([0..n, 3..6]);
    let unit = |v: Tensor<2>| v.clone() / v.powi_scalar(2).sum_dim(1).add_scalar(1e-8).sqrt();
    let b1 = unit(a1);
    let b2 = unit(a2.clone() - b1.clone() * (b1.clone() * a2).sum_dim(1));
    let c = |v: &Tensor<2>, i: usize| v.clone().slice([0..n, i..i + 1]);
    let b3 = Tensor::cat(
        vec![
            c(&b1, 1) * c(&b2, 2) - c(&b1, 2) * c(&b2, 1),
            c(&b1, 2) * c(&b2, 0) - c(&b1, 0) * c(&b2, 2),
            c(&b1, 0) * c(&b2, 1) - c(&b1, 1) * c(&b2, 0),
        ],
        1,
    );
    // Row i of the matrix is (x_i, y_i, z_i) = (b2_i, b3_i, b1_i).
    Tensor::cat(
        vec![c(&b2, 0), c(&b3, 0), c(&b1, 0), c(&b2, 1), c(&b3, 1), c(&b1, 1), c(&b2, 2), c(&b3, 2), c(&b1, 2)],
        1,
    )
    .reshape([n, 3, 3])
}

/// [`six_d_to_matrix`] on the host.
pub fn six_d_of(v: [f32; 6]) -> [[f64; 3]; 3] {
    let a1 = [f64::from(v[0]), f64::from(v[1]), f64::from(v[2]) + 1.0];
    let a2 = [f64::from(v[3]) + 1.0, f64::from(v[4]), f64::from(v[5])];
    let unit = |x: [f64; 3]| {
        let n = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + 1e-8).sqrt();
        x.map(|c| c / n)
    };
    let b1 = unit(a1);
    let d = b1[0] * a2[0] + b1[1] * a2[1] + b1[2] * a2[2];
    let b2 = unit([a2[0] - d * b1[0], a2[1] - d * b1[1], a2[2] - d * b1[2]]);
    let b3 = [b1[1] * b2[2] - b1[2] * b2[1], b1[2] * b2[0] - b1[0] * b2[2], b1[0] * b2[1] - b1[1] * b2[0]];
    [[b2[0], b3[0], b1[0]], [b2[1], b3[1], b1[1]], [b2[2], b3[2], b1[2]]]
}

/// Rotation matrix (row-major) from axis-angle, for decoding on the host.
pub fn rotation_of(r: [f32; 3]) -> [[f64; 3]; 3] {
    let (x, y, z) = (f64::from(r[0]), f64::from(r[1]), f64::from(r[2]));
    let t = (x * x + y * y + z * z).sqrt();
    if t < 1e-9 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let (kx, ky, kz) = (x / t, y / t, z / t);
    let (s, c) = t.sin_cos();
    let v = 1.0 - c;
    [
        [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
        [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
        [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
    ]
}

/// One decoded pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Objectness probability of the cell it was read at.
    pub score: f32,
    /// Model to camera rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Model origin in the camera frame, mm.
    pub t: [f64; 3],
}

impl Pose {
    /// A pose of rotation `r` and translation `t` (model to camera, mm).
    pub fn from_rt(score: f32, r: &nalgebra::Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Self {
        Self { score, r: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])), t: (*t).into() }
    }

    /// Its rotation and translation as matrices.
    pub fn rt(&self) -> (nalgebra::Matrix3<f64>, nalgebra::Vector3<f64>) {
        (nalgebra::Matrix3::from_fn(|i, j| self.r[i][j]), nalgebra::Vector3::from(self.t))
    }

    /// The camera point of the object's centre (`centre_mm`), mm.
    pub fn centre(&self, object: &ObjectFrame) -> [f64; 3] {
        let m = object.centre_mm.map(f64::from);
        std::array::from_fn(|i| self.t[i] + (0..3).map(|j| self.r[i][j] * m[j]).sum::<f64>())
    }

    /// The same rotation with the object's centre moved to the camera point `c`, mm.
    pub fn moved_to(self, c: [f64; 3], object: &ObjectFrame) -> Self {
        let m = object.centre_mm.map(f64::from);
        let t = std::array::from_fn(|i| c[i] - (0..3).map(|j| self.r[i][j] * m[j]).sum::<f64>());
        Self { t, ..self }
    }
}

impl PoseNet {
    /// The pose of image `b` of a batch: the cell of highest objectness over all levels,
    /// decoded with the window's intrinsics `[fx, fy, cx, cy]` at the network's input
    /// resolution `size` (the rotation relative to the window's ray, [`window_ray`]).
    pub fn decode(out: &PoseOutput, b: usize, k: [f32; 4], size: usize, object: &ObjectFrame) -> Pose {
        Self::decode_levels(out, b, k, size, object, 0..PoseConfig::LEVELS)
    }

    /// [`PoseNet::decode`] at the best cell of the `levels` only.
    pub fn decode_levels(
        out: &PoseOutput,
        b: usize,
        k: [f32; 4],
        size: usize,
        object: &ObjectFrame,
        levels: std::ops::Range<usize>,
    ) -> Pose {
        let mut best = (f32::NEG_INFINITY, 0usize, 0usize, 0usize);
        for (l, o) in out.objectness.iter().enumerate() {
            if !levels.contains(&l) {
                continue;
            }
            let [_, _, h, w] = o.dims();
            let v = o.clone().slice([b..b + 1, 0..1, 0..h, 0..w]).into_data().try_to_vec::<f32>().unwrap_or_default();
            for (i, &x) in v.iter().enumerate() {
                if x > best.0 {
                    best = (x, l, i / w, i % w);
                }
            }
        }
        let (logit, l, row, col) = best;
        Self::decode_cell(out, b, k, size, object, (l, row, col), logit)
    }

    /// The pose the cell `(level, row, col)` of `out`'s batch item `b` reads, its score
    /// the sigmoid of `logit` (that cell's objectness).
    pub fn decode_cell(
        out: &PoseOutput,
        b: usize,
        k: [f32; 4],
        size: usize,
        object: &ObjectFrame,
        (l, row, col): (usize, usize, usize),
        logit: f32,
    ) -> Pose {
        let cell = |t: &Tensor<4>| -> Vec<f32> {
            let c = t.dims()[1];
            t.clone()
                .slice([b..b + 1, 0..c, row..row + 1, col..col + 1])
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default()
        };
        let at = |v: &[f32], i: usize| v.get(i).copied().unwrap_or(0.0);
        let stride = PoseConfig::STRIDES[l.min(PoseConfig::LEVELS - 1)];
        let rv = cell(&out.rotation[l]);
        let r_net = if rv.len() == 6 {
            six_d_of(std::array::from_fn(|i| at(&rv, i)))
        } else {
            rotation_of([at(&rv, 0), at(&rv, 1), at(&rv, 2)])
        };
        let r = matmul3(&window_ray(k, size), &r_net);
        let tv = cell(&out.translation[l]);
        let c = decode_translation(
            [at(&tv, 0), at(&tv, 1), at(&tv, 2)],
            anchor(row, col, stride),
            stride as f32,
            k,
            object.focal_ref,
        );
        let m = object.centre_mm.map(f64::from);
        let mut t = [0.0; 3];
        for i in 0..3 {
            t[i] = f64::from(c[i]) - (r[i][0] * m[0] + r[i][1] * m[1] + r[i][2] * m[2]);
        }
        Pose { score: 1.0 / (1.0 + (-logit).exp()), r, t }
    }
}

impl PoseNet {
    /// The keypoints of image `b` of a batch in window pixels, each with its confidence:
    /// the heatmap's peak refined by the probability-weighted mean of the 3x3 cells round
    /// it, the confidence the probability there. `None` without a keypoint head.
    pub fn keypoint_pixels(out: &PoseOutput, b: usize) -> Option<Vec<([f64; 2], f64)>> {
        let t = out.keypoints.as_ref()?;
        let [_, k, h, w] = t.dims();
        let v = t.clone().slice([b..b + 1, 0..k, 0..h, 0..w]).into_data().try_to_vec::<f32>().ok()?;
        let s = KEYPOINT_STRIDE as f64;
        Some(
            v.chunks(h * w)
                .map(|logits| {
                    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let e: Vec<f64> = logits.iter().map(|&x| f64::from(x - m).exp()).collect();
                    let z: f64 = e.iter().sum();
                    let i = (0..h * w).max_by(|&a, &c| e[a].total_cmp(&e[c])).unwrap_or(0);
                    let (r0, c0) = ((i / w) as i64, (i % w) as i64);
                    let (mut acc, mut su, mut sv) = (0.0, 0.0, 0.0);
                    for r in (r0 - 1).max(0)..=(r0 + 1).min(h as i64 - 1) {
                        for c in (c0 - 1).max(0)..=(c0 + 1).min(w as i64 - 1) {
                            let p = e[r as usize * w + c as usize] / z;
                            acc += p;
                            su += p * c as f64;
                            sv += p * r as f64;
                        }
                    }
                    let (cu, cv) = if acc > 0.0 { (su / acc, sv / acc) } else { (c0 as f64, r0 as f64) };
                    // Cell i covers pixels [s i, s i + s): its centre is s i + (s - 1) / 2.
                    ([s * cu + (s - 1.0) / 2.0, s * cv + (s - 1.0) / 2.0], acc)
                })
                .collect(),
        )
    }

    /// The pose of image `b` from its keypoints (`points`, mm in the model's frame:
    /// [`PoseConfig::keypoint_model`]) by PnP ([`geom::pnp::solve`]) with the window's
    /// intrinsics `[fx, fy, cx, cy]`, each keypoint weighted by its confidence; the score
    /// is the mean confidence. `None` without a keypoint head or when PnP fails.
    pub fn decode_keypoints(out: &PoseOutput, b: usize, k: [f32; 4], points: &[[f64; 3]]) -> Option<Pose> {
        let kp = Self::keypoint_pixels(out, b)?;
        let model: Vec<nalgebra::Vector3<f64>> = points.iter().map(|p| nalgebra::Vector3::from(*p)).collect();
        let pixels: Vec<[f64; 2]> = kp.iter().map(|p| p.0).collect();
        let weights: Vec<f64> = kp.iter().map(|p| p.1.max(1e-3)).collect();
        let sol = geom::pnp::solve(&model, &pixels, &weights, k.map(f64::from))?;
        let score = (weights.iter().sum::<f64>() / weights.len() as f64) as f32;
        Some(Pose::from_rt(score, &sol.r, &sol.t))
    }
}
