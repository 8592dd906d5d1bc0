//! Camera calibrations from other tools into `camera.json`: OpenCV's `cv::FileStorage`
//! (YAML with `%YAML:1.0` and `!!opencv-matrix`, or XML), ROS `camera_info` YAML
//! (camera_calibration's file, or a `sensor_msgs/CameraInfo` message's `K`/`D`), and a
//! hand-eye result as easy_handeye (ROS 1) or easy_handeye2 (ROS 2) saves it.

mod tree;

use crate::FormatError;
use crate::camera::CameraFile;
use geom::types::Matrix4;
use std::path::Path;
pub use tree::Node;

/// Intrinsics read from a calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub k: [[f64; 3]; 3],
    /// 4, 5 or 8 coefficients, OpenCV's order (empty: none).
    pub dist: Vec<f64>,
    /// Which dialect the file was read as, for the user.
    pub source: &'static str,
}

/// Where a hand-eye calibration puts the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mount {
    /// On the robot's flange (eye in hand): the transform is `T_flange_cam`.
    Flange,
    /// Fixed beside the robot (eye on base): the transform is `T_base_cam`.
    Base,
}

/// A hand-eye calibration: the camera's mount and the transform, millimetres.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEye {
    /// Flange or base.
    pub mount: Mount,
    /// Camera frame to flange or base frame, mm.
    pub transform: Matrix4,
}

/// The file's tree, and whether it was XML.
fn read_tree(path: &Path) -> Result<(Node, bool), FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let xml = text.trim_start().starts_with('<');
    let parsed = if xml { tree::parse_xml(&text) } else { tree::parse_yaml(&text) };
    let node = parsed.map_err(|e| FormatError::invalid(path, format!("line {}: {}", e.line, e.msg)))?;
    Ok((node, xml))
}

/// The numbers of a matrix node: an `opencv-matrix` (`rows`, `cols`, `data`, checked to
/// agree), a flat or nested list, or a whitespace-separated scalar (OpenCV's XML data).
fn numbers(node: &Node, what: &str) -> Result<Vec<f64>, String> {
    let parse = |s: &str| s.parse::<f64>().map_err(|_| format!("{what}: {s:?} is not a number"));
    match node {
        Node::Scalar(s) => s.split_whitespace().map(parse).collect(),
        Node::Seq(items) => {
            let mut out = Vec::new();
            for it in items {
                out.extend(numbers(it, what)?);
            }
            Ok(out)
        }
        Node::Map(_) => {
            let data = node.get("data").ok_or_else(|| format!("{what}: a matrix without data"))?;
            let v = numbers(data, what)?;
            let dim = |k: &str| node.get(k).and_then(Node::text).map(|t| t.parse::<usize>());
            if let (Some(Ok(r)), Some(Ok(c))) = (dim("rows"), dim("cols"))
                && r * c != v.len()
            {
                return Err(format!("{what}: {r}x{c} but {} values", v.len()));
            }
            Ok(v)
        }
    }
}

fn first<'a>(root: &'a Node, keys: &[&'static str]) -> Option<(&'static str, &'a Node)> {
    keys.iter().find_map(|&k| root.get(k).map(|v| (k, v)))
}

fn size_of(root: &Node, keys: &[&'static str]) -> Result<u32, String> {
    let (k, v) = first(root, keys).ok_or_else(|| format!("no {} (the image size)", keys[0]))?;
    let t = v.text().unwrap_or("");
    t.parse::<u32>().ok().filter(|&n| n > 0).ok_or_else(|| format!("{k}: {t:?} is not a positive whole number"))
}

/// Reads the intrinsics and distortion of an OpenCV or ROS calibration file.
pub fn read_intrinsics(path: &Path) -> Result<Intrinsics, FormatError> {
    let (root, xml) = read_tree(path)?;
    intrinsics_of(&root, xml).map_err(|m| FormatError::invalid(path, m))
}

fn intrinsics_of(root: &Node, xml: bool) -> Result<Intrinsics, String> {
    let ros = root.get("camera_name").is_some() || root.get("distortion_model").is_some();
    let source = match (xml, ros) {
        (true, _) => "OpenCV FileStorage XML",
        (false, true) => "ROS camera_info YAML",
        (false, false) => "OpenCV FileStorage YAML",
    };
    let width = size_of(root, &["image_width", "width"])?;
    let height = size_of(root, &["image_height", "height"])?;
    let (kname, knode) =
        first(root, &["camera_matrix", "cameraMatrix", "K", "k"]).ok_or("no camera_matrix (nor cameraMatrix, K)")?;
    let kv = numbers(knode, kname)?;
    if kv.len() != 9 {
        return Err(format!("{kname}: {} values, a 3x3 matrix has 9", kv.len()));
    }
    let k = [[kv[0], kv[1], kv[2]], [kv[3], kv[4], kv[5]], [kv[6], kv[7], kv[8]]];
    if k[0][1] != 0.0 || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
        return Err(format!("{kname} must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {kv:?}"));
    }
    let model = root.get("distortion_model").and_then(Node::text).unwrap_or("");
    if !matches!(model, "" | "plumb_bob" | "rational_polynomial") {
        return Err(format!(
            "distortion_model {model:?} is not supported (plumb_bob and rational_polynomial are: OpenCV's 5- and 8-coefficient models)"
        ));
    }
    let dist = match first(root, &["distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "d"]) {
        Some((name, node)) => {
            let d = numbers(node, name)?;
            match d.len() {
                0 | 4 | 5 | 8 => d,
                12 | 14 => {
                    return Err(format!(
                        "{name}: {} coefficients (OpenCV's thin-prism or tilted model); camera.json holds the 4-, 5- and 8-coefficient ones",
                        d.len()
                    ));
                }
                n => return Err(format!("{name}: {n} coefficients; OpenCV's models have 4, 5, 8, 12 or 14")),
            }
        }
        None => return Err("no distortion_coefficients (nor dist_coeffs, D); give [] for an ideal lens".into()),
    };
    Ok(Intrinsics { width, height, k, dist, source })
}

/// Reads a hand-eye calibration: easy_handeye's `eye_on_hand` and `transformation` (`x y
/// z qx qy qz qw`), or easy_handeye2's `parameters.calibration_type` and `transform`
/// (`translation`, `rotation`). Translations are in metres (ROS's unit).
pub fn read_hand_eye(path: &Path) -> Result<HandEye, FormatError> {
    let (root, _) = read_tree(path)?;
    hand_eye_of(&root).map_err(|m| FormatError::invalid(path, m))
}

fn hand_eye_of(root: &Node) -> Result<HandEye, String> {
    let num = |n: Option<&Node>, what: &str| -> Result<f64, String> {
        let t = n.and_then(Node::text).ok_or_else(|| format!("no {what}"))?;
        t.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| format!("{what}: {t:?} is not a number"))
    };
    let flag = |t: &str| match t {
        "true" | "True" | "TRUE" => Some(true),
        "false" | "False" | "FALSE" => Some(false),
        _ => None,
    };
    let kind = root.get("parameters").and_then(|p| p.get("calibration_type")).and_then(Node::text);
    let mount = match (root.get("eye_on_hand").and_then(Node::text), kind) {
        (Some(t), _) => match flag(t) {
            Some(true) => Mount::Flange,
            Some(false) => Mount::Base,
            None => return Err(format!("eye_on_hand: {t:?} is not true or false")),
        },
        (None, Some("eye_in_hand")) => Mount::Flange,
        (None, Some("eye_on_base")) => Mount::Base,
        (None, Some(t)) => return Err(format!("calibration_type: {t:?} is not eye_in_hand or eye_on_base")),
        (None, None) => {
            return Err("no eye_on_hand (easy_handeye) nor parameters.calibration_type (easy_handeye2)".into());
        }
    };
    let (t, q) = if let Some(tr) = root.get("transformation") {
        let g = |k: &str| num(tr.get(k), &format!("transformation.{k}"));
        ([g("x")?, g("y")?, g("z")?], [g("qw")?, g("qx")?, g("qy")?, g("qz")?])
    } else if let Some(tr) = root.get("transform") {
        let (p, r) = (tr.get("translation"), tr.get("rotation"));
        let g = |n: Option<&Node>, base: &str, k: &str| num(n.and_then(|n| n.get(k)), &format!("transform.{base}.{k}"));
        (
            [g(p, "translation", "x")?, g(p, "translation", "y")?, g(p, "translation", "z")?],
            [g(r, "rotation", "w")?, g(r, "rotation", "x")?, g(r, "rotation", "y")?, g(r, "rotation", "z")?],
        )
    } else {
        return Err("no transformation (easy_handeye) nor transform (easy_handeye2)".into());
    };
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(format!("the rotation quaternion has length {norm}, not 1"));
    }
    let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(uq.to_rotation_matrix().matrix());
    for (i, v) in t.iter().enumerate() {
        m[(i, 3)] = v * 1000.0;
    }
    Ok(HandEye { mount, transform: m })
}

fn rows(m: &Matrix4) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Where the imported camera's extrinsics and plane distance came from.
#[derive(Debug, Clone, PartialEq)]
pub enum Extrinsics {
    /// The base camera.json's, unchanged.
    FromBase,
    /// A fixed camera's hand-eye `T_base_cam`; `z_c_mm` along its optical axis to the
    /// plane `z = 0`, the axis `tilt_deg` off straight down.
    Fixed {
        /// Distance to the working plane, mm.
        z_c_mm: f64,
        /// The optical axis' angle to the plane's downward normal, degrees.
        tilt_deg: f64,
    },
    /// A flange camera's `T_flange_cam`; `z_c_mm` is the base's.
    Flange,
}

/// The camera.json of `intrinsics` with a hand-eye result, or the extrinsics and
/// `z_c_mm` of `base` without one.
pub fn camera_file(
    intr: &Intrinsics,
    hand_eye: Option<&HandEye>,
    base: &CameraFile,
) -> Result<(CameraFile, Extrinsics), String> {
    let mut dist = intr.dist.clone();
    if dist.is_empty() {
        dist = vec![0.0; 5];
    }
    let mut out = CameraFile {
        width: intr.width,
        height: intr.height,
        k: intr.k,
        dist,
        z_c_mm: base.z_c_mm,
        t_base_cam: base.t_base_cam,
        t_flange_cam: base.t_flange_cam,
    };
    let how = match hand_eye {
        None => Extrinsics::FromBase,
        Some(HandEye { mount: Mount::Flange, transform }) => {
            out.t_base_cam = None;
            out.t_flange_cam = Some(rows(transform));
            Extrinsics::Flange
        }
        Some(HandEye { mount: Mount::Base, transform }) => {
            // The plane is z = 0 in the base frame; the camera at c looks along axis a.
            let (c, a) = (transform[(2, 3)], transform[(2, 2)]);
            if a >= -1e-6 || c <= 0.0 {
                return Err(format!(
                    "the hand-eye camera does not look down at the working plane z = 0 (height {:.1} mm, optical axis z {a:.3})",
                    c
                ));
            }
            out.z_c_mm = c / -a;
            out.t_base_cam = Some(rows(transform));
            out.t_flange_cam = None;
            Extrinsics::Fixed { z_c_mm: out.z_c_mm, tilt_deg: (-a).clamp(-1.0, 1.0).acos().to_degrees() }
        }
    };
    Ok((out, how))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const OPENCV_YAML: &str = "%YAML:1.0\n---\ncalibration_time: \"2026-12-24\"\nimage_width: 1280\nimage_height: 720\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 9.1e+02, 0., 6.4e+02, 0., 9.2e+02, 3.6e+02, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.1, 0.05, 1e-3, -2e-3, 0.01 ]\navg_reprojection_error: 0.2\n";

    #[test]
    fn opencv_yaml_xml_and_ros_read_alike() {
        let dir = tempfile::tempdir().unwrap();
        let a = read_intrinsics(&file(dir.path(), "cv.yml", OPENCV_YAML)).unwrap();
        assert_eq!((a.width, a.height, a.source), (1280, 720, "OpenCV FileStorage YAML"));
        assert_eq!(a.k, [[910.0, 0.0, 640.0], [0.0, 920.0, 360.0], [0.0, 0.0, 1.0]]);
        assert_eq!(a.dist, vec![-0.1, 0.05, 1e-3, -2e-3, 0.01]);
        let xml = "<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_width>1280</image_width>\n<image_height>720</image_height>\n<camera_matrix type_id=\"opencv-matrix\">\n  <rows>3</rows>\n  <cols>3</cols>\n  <dt>d</dt>\n  <data>\n    9.1e+02 0. 6.4e+02 0. 9.2e+02 3.6e+02 0. 0. 1.</data></camera_matrix>\n<distortion_coefficients type_id=\"opencv-matrix\">\n  <rows>5</rows>\n  <cols>1</cols>\n  <dt>d</dt>\n  <data>\n    -0.1 0.05 1e-3 -2e-3 0.01</data></distortion_coefficients>\n</opencv_storage>\n";
        let b = read_intrinsics(&file(dir.path(), "cv.xml", xml)).unwrap();
        assert_eq!((b.k, &b.dist, b.source), (a.k, &a.dist, "OpenCV FileStorage XML"));
        let ros = "image_width: 1280\nimage_height: 720\ncamera_name: cell\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [910, 0, 640, 0, 920, 360, 0, 0, 1]\ndistortion_model: rational_polynomial\ndistortion_coefficients:\n  rows: 1\n  cols: 8\n  data: [-0.1, 0.05, 0.001, -0.002, 0.01, 0.02, 0.0, 0.0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n";
        let c = read_intrinsics(&file(dir.path(), "ros.yaml", ros)).unwrap();
        assert_eq!((c.k, c.dist.len(), c.source), (a.k, 8, "ROS camera_info YAML"));
        // A CameraInfo message as `ros2 topic echo` prints it.
        let msg = "height: 720\nwidth: 1280\ndistortion_model: plumb_bob\nd: [-0.1, 0.05, 0.001, -0.002, 0.01]\nk: [910.0, 0.0, 640.0, 0.0, 920.0, 360.0, 0.0, 0.0, 1.0]\n";
        assert_eq!(read_intrinsics(&file(dir.path(), "msg.yaml", msg)).unwrap().k, a.k);
    }

    #[test]
    fn a_bad_calibration_names_the_file_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            (OPENCV_YAML.replace("image_width: 1280\n", ""), "no image_width"),
            (OPENCV_YAML.replace("cols: 5", "cols: 4"), "1x4 but 5 values"),
            (OPENCV_YAML.replace("9.2e+02, 3.6e+02", "9.2e+02, x"), "\"x\" is not a number"),
            (OPENCV_YAML.replace("9.1e+02, 0.,", "9.1e+02, 2.,"), "no skew"),
            (
                OPENCV_YAML
                    .replace("[ -0.1, 0.05, 1e-3, -2e-3, 0.01 ]", "[1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]")
                    .replace("cols: 5", "cols: 12"),
                "thin-prism",
            ),
            (format!("{OPENCV_YAML}distortion_model: equidistant\n"), "equidistant"),
            ("image_width: 640\nimage_height: [1, 2\n".to_string(), "line 2"),
        ];
        for (i, (text, want)) in cases.iter().enumerate() {
            let p = file(dir.path(), &format!("bad{i}.yml"), text);
            let e = read_intrinsics(&p).unwrap_err().to_string();
            assert!(e.contains(&format!("bad{i}.yml")) && e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn hand_eye_files_of_both_easy_handeyes() {
        let dir = tempfile::tempdir().unwrap();
        // A quarter turn about z, 0.1 m along x.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let one = format!(
            "eye_on_hand: true\ntransformation:\n  qw: {h}\n  qx: 0.0\n  qy: 0.0\n  qz: {h}\n  x: 0.1\n  y: 0.0\n  z: 0.05\n"
        );
        let a = read_hand_eye(&file(dir.path(), "he1.yaml", &one)).unwrap();
        assert_eq!(a.mount, Mount::Flange);
        assert!((a.transform[(0, 3)] - 100.0).abs() < 1e-9 && (a.transform[(2, 3)] - 50.0).abs() < 1e-9);
        assert!((a.transform[(1, 0)] - 1.0).abs() < 1e-12, "x turns into y");
        let two = format!(
            "parameters:\n  calibration_type: eye_on_base\n  robot_base_frame: base_link\ntransform:\n  translation: {{x: 0.1, y: 0.0, z: 0.05}}\n  rotation: {{x: 0.0, y: 0.0, z: {h}, w: {h}}}\n"
        );
        let b = read_hand_eye(&file(dir.path(), "he2.yaml", &two)).unwrap();
        assert_eq!(b.mount, Mount::Base);
        assert!((b.transform - a.transform).abs().max() < 1e-12);
        let bad = one.replace(&format!("qw: {h}"), "qw: 0.2");
        let e = read_hand_eye(&file(dir.path(), "he3.yaml", &bad)).unwrap_err().to_string();
        assert!(e.contains("he3.yaml") && e.contains("quaternion"), "{e}");
        let e = read_hand_eye(&file(dir.path(), "he4.yaml", "transformation: {x: 0}\n")).unwrap_err().to_string();
        assert!(e.contains("eye_on_hand"), "{e}");
    }

    #[test]
    fn a_fixed_camera_s_plane_distance_comes_from_its_hand_eye_pose() {
        let intr = Intrinsics {
            width: 640,
            height: 480,
            k: [[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]],
            dist: vec![],
            source: "t",
        };
        let base = CameraFile::from_camera(&geom::Camera::default());
        let (f, how) = camera_file(&intr, None, &base).unwrap();
        assert_eq!((how, f.z_c_mm, f.t_base_cam, f.dist.len()), (Extrinsics::FromBase, 400.0, base.t_base_cam, 5));
        // Looking straight down from 650 mm.
        let mut t = Matrix4::identity();
        t[(1, 1)] = -1.0;
        t[(2, 2)] = -1.0;
        t[(2, 3)] = 650.0;
        let (f, how) = camera_file(&intr, Some(&HandEye { mount: Mount::Base, transform: t }), &base).unwrap();
        assert_eq!(how, Extrinsics::Fixed { z_c_mm: 650.0, tilt_deg: 0.0 });
        assert_eq!(f.z_c_mm, 650.0);
        f.to_camera(Path::new("c.json"), None).unwrap();
        // Looking up: refused.
        let up = Matrix4::identity();
        assert!(
            camera_file(&intr, Some(&HandEye { mount: Mount::Base, transform: up }), &base)
                .unwrap_err()
                .contains("look down")
        );
        let (f, how) = camera_file(&intr, Some(&HandEye { mount: Mount::Flange, transform: up }), &base).unwrap();
        assert_eq!((how, f.t_base_cam, f.z_c_mm), (Extrinsics::Flange, None, 400.0));
    }
}
