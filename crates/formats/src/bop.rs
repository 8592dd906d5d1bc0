//! BOP files (bop_toolkit's `inout`): the binary PLY model, `models_info.json`, the BOP
//! `camera.json`, and per scene `scene_gt.json`, `scene_camera.json`,
//! `scene_gt_info.json`.

use crate::FormatError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A triangle mesh with per-vertex normals, millimetres.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Unit normals, one a vertex.
    pub normals: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
}

/// Binary little-endian PLY with `x y z nx ny nz` floats and `vertex_indices` faces.
pub fn encode_ply(mesh: &Mesh) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment sole-deburring toolchain tool model, mm\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.faces.len()
    );
    let mut out = header.into_bytes();
    for (v, n) in mesh.vertices.iter().zip(&mesh.normals) {
        for c in v.iter().chain(n) {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        out.push(3);
        for &i in f {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out
}

/// Reads the PLY [`encode_ply`] writes (the layout bop_toolkit's `load_ply` reads).
pub fn read_ply(path: &Path) -> Result<Mesh, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    let bad = |m: &str| FormatError::invalid(path, m);
    let end = bytes.windows(11).position(|w| w == b"end_header\n").ok_or_else(|| bad("no PLY header"))? + 11;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("PLY header is not text"))?;
    if !header.starts_with("ply\nformat binary_little_endian 1.0") {
        return Err(bad("not a binary little-endian PLY"));
    }
    let count = |name: &str| {
        header.lines().find_map(|l| l.strip_prefix(&format!("element {name} "))?.trim().parse::<usize>().ok())
    };
    let (nv, nf) =
        (count("vertex").ok_or_else(|| bad("no vertex count"))?, count("face").ok_or_else(|| bad("no face count"))?);
    let mut p = end;
    let f32_at = |p: &mut usize| -> Result<f32, FormatError> {
        let b = bytes.get(*p..*p + 4).ok_or_else(|| bad("PLY data ends early"))?;
        *p += 4;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    let mut vertices = Vec::with_capacity(nv);
    let mut normals = Vec::with_capacity(nv);
    for _ in 0..nv {
        let v = [f32_at(&mut p)?, f32_at(&mut p)?, f32_at(&mut p)?];
        let n = [f32_at(&mut p)?, f32_at(&mut p)?, f32_at(&mut p)?];
        vertices.push(v);
        normals.push(n);
    }
    let mut faces = Vec::with_capacity(nf);
    for _ in 0..nf {
        if bytes.get(p) != Some(&3) {
            return Err(bad("faces must be triangles"));
        }
        p += 1;
        let mut f = [0u32; 3];
        for k in &mut f {
            let b = bytes.get(p..p + 4).ok_or_else(|| bad("PLY data ends early"))?;
            *k = i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u32;
            p += 4;
        }
        if f.iter().any(|&i| i as usize >= nv) {
            return Err(bad("a face indexes past the vertices"));
        }
        faces.push(f);
    }
    Ok(Mesh { vertices, normals, faces })
}

/// One model's entry in `models_info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Largest vertex-to-vertex distance, mm.
    pub diameter: f64,
    /// Bounding box corner.
    pub min_x: f64,
    /// Bounding box corner.
    pub min_y: f64,
    /// Bounding box corner.
    pub min_z: f64,
    /// Bounding box size.
    pub size_x: f64,
    /// Bounding box size.
    pub size_y: f64,
    /// Bounding box size.
    pub size_z: f64,
}

/// The BOP `camera.json` of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BopCamera {
    /// Principal point.
    pub cx: f64,
    /// Principal point.
    pub cy: f64,
    /// Focal length.
    pub fx: f64,
    /// Focal length.
    pub fy: f64,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Depth unit in mm (1: depth PNGs hold millimetres).
    pub depth_scale: f64,
}

/// One instance in `scene_gt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtPose {
    /// Model to camera rotation, row-major.
    #[serde(rename = "cam_R_m2c")]
    pub cam_r_m2c: [f64; 9],
    /// Model to camera translation, mm.
    pub cam_t_m2c: [f64; 3],
    /// Object id (1: the tool).
    pub obj_id: u32,
}

/// One image in `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneCamera {
    /// `[fx, 0, cx, 0, fy, cy, 0, 0, 1]`.
    #[serde(rename = "cam_K")]
    pub cam_k: [f64; 9],
    /// Depth unit in mm.
    pub depth_scale: f64,
}

/// One instance in `scene_gt_info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInfo {
    /// `[x, y, w, h]` of the full silhouette (may reach outside the image, as BOP's).
    pub bbox_obj: [i64; 4],
    /// `[x, y, w, h]` of the visible part, `[-1, -1, -1, -1]` when none.
    pub bbox_visib: [i64; 4],
    /// Pixels of the whole silhouette, also where it falls outside the image (as
    /// bop_toolkit's `calc_gt_info.py` counts them).
    pub px_count_all: u64,
    /// Pixels of the silhouette inside the image with a valid depth.
    pub px_count_valid: u64,
    /// Visible pixels.
    pub px_count_visib: u64,
    /// `px_count_visib / px_count_all`.
    pub visib_fract: f64,
}

/// `scene_gt.json`: image id (as a string key) to instances.
pub type SceneGt = BTreeMap<String, Vec<GtPose>>;
/// `scene_camera.json`.
pub type SceneCameras = BTreeMap<String, SceneCamera>;
/// `scene_gt_info.json`.
pub type SceneGtInfo = BTreeMap<String, Vec<GtInfo>>;

/// One pose result (`predict-pose`, `eval --poses`): DESIGN.md's JSON list entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseResult {
    /// Scene.
    pub scene_id: u32,
    /// Image.
    pub im_id: u32,
    /// Object.
    pub obj_id: u32,
    /// Confidence.
    pub score: f64,
    /// Rotation, row-major.
    #[serde(rename = "R")]
    pub r: [f64; 9],
    /// Translation, mm.
    pub t: [f64; 3],
}

/// One image of a BOP split with its camera and ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitImage {
    /// Scene id (the folder's number).
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// `rgb/<im:06d>.png`.
    pub rgb: PathBuf,
    /// `[fx, fy, cx, cy]` from `scene_camera.json`.
    pub k: [f64; 4],
    /// The instances of `scene_gt.json` (empty when it has none for the image).
    pub gt: Vec<GtPose>,
    /// Each instance's visible fraction from `scene_gt_info.json`, where the scene has
    /// one (`None` otherwise); as long as `gt`.
    pub visib_fract: Vec<Option<f64>>,
}

/// The images of `dir/<split>/<scene>/`, scenes and images in id order, with their
/// cameras and ground truth. A split folder with no scene, a scene without
/// `scene_camera.json`, an image id that is not a number or an image without a camera is
/// an error naming the file.
pub fn read_split(dir: &Path, split: &str) -> Result<Vec<SplitImage>, FormatError> {
    let part = dir.join(split);
    if !part.is_dir() {
        return Err(FormatError::invalid(&part, "not a BOP split: no such folder"));
    }
    let entries = std::fs::read_dir(&part).map_err(|e| FormatError::io(&part, e))?;
    let mut scenes: Vec<(u32, PathBuf)> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("scene_camera.json").is_file() || p.join("scene_gt.json").is_file())
        .filter_map(|p| Some((p.file_name()?.to_str()?.parse::<u32>().ok()?, p)))
        .collect();
    if scenes.is_empty() {
        return Err(FormatError::invalid(&part, "not a BOP split: no <scene>/scene_camera.json"));
    }
    scenes.sort();
    let mut out = Vec::new();
    for (scene_id, s) in scenes {
        let cams: SceneCameras = crate::io::read_json(&s.join("scene_camera.json"))?;
        let gt_path = s.join("scene_gt.json");
        let gt: SceneGt = if gt_path.is_file() { crate::io::read_json(&gt_path)? } else { SceneGt::new() };
        let info_path = s.join("scene_gt_info.json");
        let info: SceneGtInfo =
            if info_path.is_file() { crate::io::read_json(&info_path)? } else { SceneGtInfo::new() };
        let mut ims = Vec::with_capacity(cams.len());
        for (key, cam) in &cams {
            let im_id: u32 = key.parse().map_err(|_| {
                FormatError::invalid(s.join("scene_camera.json"), format!("image id {key:?} is not a number"))
            })?;
            let k = cam.cam_k;
            if !(k[0] > 0.0 && k[4] > 0.0) {
                return Err(FormatError::invalid(
                    s.join("scene_camera.json"),
                    format!("image {key}: a singular cam_K"),
                ));
            }
            ims.push(SplitImage {
                scene_id,
                im_id,
                rgb: s.join("rgb").join(format!("{im_id:06}.png")),
                k: [k[0], k[4], k[2], k[5]],
                gt: gt.get(key).cloned().unwrap_or_default(),
                visib_fract: (0..gt.get(key).map_or(0, Vec::len))
                    .map(|i| info.get(key).and_then(|v| v.get(i)).map(|g| g.visib_fract))
                    .collect(),
            });
        }
        if let Some(key) = gt.keys().find(|k| !cams.contains_key(*k)) {
            return Err(FormatError::invalid(&gt_path, format!("image {key} has ground truth but no camera")));
        }
        ims.sort_by_key(|i| i.im_id);
        out.extend(ims);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ply_round_trip_and_errors() {
        let m = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.5, -1.0]],
            normals: vec![[0.0, 0.0, 1.0]; 3],
            faces: vec![[0, 1, 2]],
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.ply");
        crate::io::write_atomic(&p, &encode_ply(&m)).unwrap();
        assert_eq!(read_ply(&p).unwrap(), m);
        std::fs::write(&p, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
        assert!(read_ply(&p).unwrap_err().to_string().contains("m.ply"));
    }
}
