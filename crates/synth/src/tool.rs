//! The universal hand deburring tool of the paper's Fig. 4a as a triangle mesh, in mm.
//!
//! Model frame: `z` along the tool from the handle's end (`z = 0`) to the tip; the
//! hooked blade curls towards `+x`, its cutting edge on the inside of the hook (the side
//! facing `-x` at the tip). The handle is rotationally symmetric; the blade is not, so
//! one pose describes the tool and its roll about `z` matters.

use formats::bop::{Mesh, ModelInfo};

/// Parts, for materials.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The round plastic handle.
    Handle,
    /// The thin steel shaft.
    Shaft,
    /// The hooked blade.
    Blade,
}

/// The tool: its mesh, the part of each face and the tool centre point.
#[derive(Debug, Clone)]
pub struct ToolModel {
    /// The mesh, mm.
    pub mesh: Mesh,
    /// The part of each face.
    pub parts: Vec<Part>,
    /// The blade's tip, the TCP, mm.
    pub tcp: [f64; 3],
}

const RING: usize = 24;

/// Builds the tool.
pub fn tool_model() -> ToolModel {
    let mut v: Vec<[f32; 3]> = Vec::new();
    let mut n: Vec<[f32; 3]> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut parts = Vec::new();
    // Lathe profile (z, r): rounded handle, a collar, the shaft.
    let profile: [(f64, f64, Part); 13] = std::array::from_fn(|k| {
        let (z, r) = geom::tool::PROFILE[k];
        (z, r, if k < geom::tool::SHAFT_FROM { Part::Handle } else { Part::Shaft })
    });
    // Pole at the handle's end.
    v.push([0.0, 0.0, 0.0]);
    n.push([0.0, 0.0, -1.0]);
    for (k, &(z, r, _)) in profile.iter().enumerate() {
        // Normal from the profile's slope.
        let (zp, rp) = if k == 0 { (0.0, 0.0) } else { (profile[k - 1].0, profile[k - 1].1) };
        let (zn, rn) = profile.get(k + 1).map_or((z + 1.0, 0.0), |q| (q.0, q.1));
        let (dz, dr) = (zn - zp, rn - rp);
        let len = (dz * dz + dr * dr).sqrt().max(1e-9);
        let (nr, nz) = (dz / len, -dr / len);
        for j in 0..RING {
            let a = std::f64::consts::TAU * j as f64 / RING as f64;
            v.push([(r * a.cos()) as f32, (r * a.sin()) as f32, z as f32]);
            n.push([(nr * a.cos()) as f32, (nr * a.sin()) as f32, nz as f32]);
        }
    }
    let ring = |k: usize, j: usize| (1 + k * RING + j % RING) as u32;
    for j in 0..RING {
        faces.push([0, ring(0, j + 1), ring(0, j)]);
        parts.push(Part::Handle);
    }
    for k in 0..profile.len() - 1 {
        for j in 0..RING {
            let (a, b, c, d) = (ring(k, j), ring(k, j + 1), ring(k + 1, j + 1), ring(k + 1, j));
            faces.push([a, b, c]);
            faces.push([a, c, d]);
            let part = if profile[k + 1].2 == Part::Handle { Part::Handle } else { Part::Shaft };
            parts.push(part);
            parts.push(part);
        }
    }
    // The blade: a strip 3.2 mm wide (y) and 1 mm thick swept along a hook in the x-z
    // plane: up from the shaft, over an arc of radius 6 mm towards +x and down.
    let (cx, cz, radius) = (6.0, 146.0, 6.0);
    let mut centre: Vec<([f64; 3], [f64; 3])> = vec![([0.0, 0.0, 138.0], [1.0, 0.0, 0.0])];
    let steps = 16;
    for s in 0..=steps {
        let a = std::f64::consts::PI * (1.0 - 1.35 * s as f64 / steps as f64);
        let p = [cx + radius * a.cos(), 0.0, cz + radius * a.sin()];
        let normal = [a.cos(), 0.0, a.sin()]; // outward from the arc's centre
        centre.push((p, normal));
    }
    let base = v.len() as u32;
    let (half_w, half_t) = (1.6, 0.5);
    for (p, nn) in &centre {
        // Corners: +-y (width), +-normal (thickness).
        for (sy, st) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            v.push([(p[0] + st * half_t * nn[0]) as f32, (sy * half_w) as f32, (p[2] + st * half_t * nn[2]) as f32]);
            // Corner normals: the average of the two faces meeting there.
            let (ny, nt) = (sy * std::f64::consts::FRAC_1_SQRT_2, st * std::f64::consts::FRAC_1_SQRT_2);
            n.push([(nt * nn[0]) as f32, ny as f32, (nt * nn[2]) as f32]);
        }
    }
    for s in 0..centre.len() as u32 - 1 {
        let (a, b) = (base + 4 * s, base + 4 * (s + 1));
        for e in 0..4u32 {
            let (i, j) = (e, (e + 1) % 4);
            faces.push([a + i, b + i, b + j]);
            faces.push([a + i, b + j, a + j]);
            parts.push(Part::Blade);
            parts.push(Part::Blade);
        }
    }
    let last = base + 4 * (centre.len() as u32 - 1);
    for (a, c) in [(base, [0, 2, 1, 0, 3, 2]), (last, [0, 1, 2, 0, 2, 3])] {
        faces.push([a + c[0], a + c[1], a + c[2]]);
        faces.push([a + c[3], a + c[4], a + c[5]]);
        parts.push(Part::Blade);
        parts.push(Part::Blade);
    }
    let tip = centre.last().map_or([0.0; 3], |c| c.0);
    ToolModel { mesh: Mesh { vertices: v, normals: n, faces }, parts, tcp: tip }
}

/// `models_info.json`'s entry: the diameter (largest vertex-to-vertex distance) and the
/// bounding box.
pub fn model_info(mesh: &Mesh) -> ModelInfo {
    let vs = &mesh.vertices;
    let mut diameter = 0f64;
    for (i, a) in vs.iter().enumerate() {
        for b in &vs[i + 1..] {
            let d: f64 = (0..3).map(|k| (f64::from(a[k]) - f64::from(b[k])).powi(2)).sum();
            diameter = diameter.max(d);
        }
    }
    let lo = |k: usize| vs.iter().map(|v| f64::from(v[k])).fold(f64::MAX, f64::min);
    let hi = |k: usize| vs.iter().map(|v| f64::from(v[k])).fold(f64::MIN, f64::max);
    ModelInfo {
        diameter: diameter.sqrt(),
        min_x: lo(0),
        min_y: lo(1),
        min_z: lo(2),
        size_x: hi(0) - lo(0),
        size_y: hi(1) - lo(1),
        size_z: hi(2) - lo(2),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tool_is_about_150_mm_and_closed_enough() {
        let t = tool_model();
        let info = model_info(&t.mesh);
        assert!((145.0..160.0).contains(&info.size_z), "{info:?}");
        assert!(info.diameter >= info.size_z && info.diameter < 170.0);
        assert!(t.mesh.vertices.len() < 3000);
        assert_eq!(t.parts.len(), t.mesh.faces.len());
        assert!(t.tcp[0] > 5.0, "the hook curls towards +x: {:?}", t.tcp);
        for nrm in &t.mesh.normals {
            let l = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt();
            assert!((l - 1.0).abs() < 1e-3 || l == 0.0, "{l}");
        }
    }
}
