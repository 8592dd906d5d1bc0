//! `toolchain import camera`: an OpenCV calibration and an easy_handeye result of the
//! bundled sample camera give back that camera.json; `--base`, `--hand-eye` and
//! `--overwrite` each change what is written; a bad file is named and nothing written.

use crate::util::{self, fails_with, ok, repo, tempdir, toolchain};
use std::path::Path;

const OPENCV: &str = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 615., 0., 320., 0., 615., 240., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n";

/// The sample camera's T_base_cam (a half turn about x, 450 mm along x, 400 mm up) as
/// easy_handeye saves it, in metres.
const HAND_EYE: &str = "eye_on_hand: false\nrobot_base_frame: base_link\ntracking_base_frame: camera_link\ntransformation:\n  qw: 0.0\n  qx: 1.0\n  qy: 0.0\n  qz: 0.0\n  x: 0.45\n  y: 0.0\n  z: 0.4\n";

fn camera(p: &Path) -> geom::Camera {
    formats::camera::read_camera(p, None).unwrap()
}

#[test]
fn an_opencv_calibration_and_a_hand_eye_result_give_the_sample_camera() {
    let dir = tempdir();
    let (calib, he) = (dir.path().join("calib.yml"), dir.path().join("handeye.yaml"));
    std::fs::write(&calib, OPENCV).unwrap();
    std::fs::write(&he, HAND_EYE.replace("z: 0.4", "z: 0.6")).unwrap();
    let out = dir.path().join("camera.json");
    let import = |extra: &[&str]| {
        let mut c = toolchain();
        c.args(["import", "camera", "--from"]).arg(&calib).arg("--out").arg(&out).args(extra);
        c
    };
    // Without --hand-eye: the sample camera's extrinsics and z_c_mm, and it says so.
    let o = ok(&mut import(&[]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("come from the bundled sample camera"));
    let sample = camera(&repo().join("datasets/samples/sole/camera.json"));
    assert_eq!(camera(&out), sample);
    // An existing file is kept unless --overwrite.
    fails_with(&mut import(&[]), "already there; --overwrite replaces it");
    // --hand-eye (a fixed camera 600 mm up): T_base_cam from it, z_c_mm 600.
    let he_arg = he.to_str().unwrap();
    let o = ok(&mut import(&["--hand-eye", he_arg, "--overwrite"]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("z_c_mm 600.0"), "{}", String::from_utf8_lossy(&o.stderr));
    let c = camera(&out);
    assert_eq!((c.z_c_mm, c.t_base_cam[(2, 3)]), (600.0, 600.0));
    assert_eq!(c.t_base_cam.fixed_view::<3, 3>(0, 0), sample.t_base_cam.fixed_view::<3, 3>(0, 0));
    // The sample's own hand-eye gives the sample camera exactly.
    std::fs::write(&he, HAND_EYE).unwrap();
    ok(&mut import(&["--hand-eye", he_arg, "--overwrite"]));
    assert_eq!(camera(&out), sample);
    // --base: its extrinsics and z_c_mm, and the calibration's intrinsics and distortion.
    let base = dir.path().join("base.json");
    let mut far = sample.clone();
    far.z_c_mm = 520.0;
    far.t_base_cam[(2, 3)] = 520.0;
    formats::camera::write_camera(&base, &far).unwrap();
    std::fs::write(&calib, OPENCV.replace("[ 0., 0., 0., 0., 0. ]", "[ -0.1, 0.02, 0., 0., 0. ]")).unwrap();
    ok(&mut import(&["--base", base.to_str().unwrap(), "--overwrite"]));
    let c = camera(&out);
    assert_eq!((c.z_c_mm, c.t_base_cam, c.dist[..2].to_vec()), (520.0, far.t_base_cam, vec![-0.1, 0.02]));
    // A camera on the flange: T_flange_cam, and plan is told it needs the flange pose.
    std::fs::write(&he, HAND_EYE.replace("eye_on_hand: false", "eye_on_hand: true")).unwrap();
    let o = ok(&mut import(&["--hand-eye", he_arg, "--overwrite"]));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--flange-pose"));
    let written = crate::util::json(&out);
    assert!(written.get("T_flange_cam").is_some() && written.get("T_base_cam").is_none(), "{written}");
}

#[test]
fn a_bad_calibration_is_named_and_nothing_is_written() {
    let dir = tempdir();
    let out = dir.path().join("camera.json");
    for (name, text, needle) in [
        ("skew.yml", OPENCV.replace("615., 0., 320.", "615., 3., 320."), "skew.yml: camera_matrix must be"),
        ("short.yml", OPENCV.replace("0., 0., 1. ]", "0., 0. ]"), "short.yml: camera_matrix: 3x3 but 8 values"),
        ("broken.yml", OPENCV.replace("0., 0., 1. ]", "0., 0., 1."), "broken.yml: line 9: an unclosed [ or {"),
        (
            "fisheye.yaml",
            format!("{OPENCV}distortion_model: equidistant\n"),
            "fisheye.yaml: distortion_model \"equidistant\"",
        ),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        fails_with(&mut tc!("import camera --from", &p, "--out", &out), needle);
        assert!(!out.exists());
    }
    let calib = util::written(dir.path(), "calib.yml", OPENCV);
    let he = util::written(dir.path(), "up.yaml", HAND_EYE.replace("qw: 0.0\n  qx: 1.0", "qw: 1.0\n  qx: 0.0"));
    let mut c = tc!("import camera --from", &calib, "--hand-eye", &he, "--out", &out);
    fails_with(&mut c, "up.yaml: the hand-eye camera does not look down");
    assert!(!out.exists());
}

/// OpenCV's 8-coefficient model, read from both formats, projects as `cv2.projectPoints`
/// does: the expected pixels computed by hand from OpenCV's documented formula
/// (`x'' = x' (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6) + 2 p1 x' y' +
/// p2 (r^2 + 2 x'^2)`, and `y''` alike), and a pixel maps back to its ray.
#[test]
fn both_formats_project_as_opencv_s_model() {
    let dir = tempdir();
    let d = "[ -0.28, 0.09, 0.0012, -0.0008, -0.01, 0.02, -0.004, 0.001 ]";
    let opencv = format!(
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 612.5, 0., 318., 0., 610., 243.5, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 8\n   dt: d\n   data: {d}\n"
    );
    let ros = format!(
        "image_width: 640\nimage_height: 480\ncamera_name: top\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [612.5, 0, 318, 0, 610, 243.5, 0, 0, 1]\ndistortion_model: rational_polynomial\ndistortion_coefficients:\n  rows: 1\n  cols: 8\n  data: {d}\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [612.5, 0, 318, 0, 0, 610, 243.5, 0, 0, 0, 1, 0]\n"
    );
    let cases = [
        ([120.0, -80.0, 400.0], [494.648505434, 126.267872583]),
        ([-150.0, 110.0, 420.0], [110.944950744, 394.793997274]),
        ([10.0, 5.0, 390.0], [333.700693419, 251.319106582]),
    ];
    for (name, text) in [("calib.yml", opencv), ("camera_info.yaml", ros)] {
        let (from, out) = (dir.path().join(name), dir.path().join(format!("{name}.json")));
        std::fs::write(&from, text).unwrap();
        ok(&mut tc!("import camera --from", &from, "--out", &out));
        let c = camera(&out);
        for (p, want) in cases {
            let px = c.project(geom::types::Point3::new(p[0], p[1], p[2])).unwrap();
            assert!((px.x - want[0]).abs() < 1e-6 && (px.y - want[1]).abs() < 1e-6, "{name}: {px:?} vs {want:?}");
            let ray = c.pixel_to_cam(px).unwrap();
            let (x, y) = (ray.x / ray.z, ray.y / ray.z);
            assert!((x - p[0] / p[2]).abs() < 1e-9 && (y - p[1] / p[2]).abs() < 1e-9, "{name}: back to the ray");
        }
    }
}
