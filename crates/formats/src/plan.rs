//! The plan `plan` writes (`DESIGN.md`, "plan JSON"), and its CSV and ROS forms.

use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// A whole plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanFile {
    /// Format version, 1.
    pub version: u32,
    /// The input image.
    pub image: String,
    /// The sole found.
    pub sole: Sole,
    /// P.O.A. of the fitted template.
    pub poa: f64,
    /// The fitted template's placement.
    pub template: TemplatePose,
    /// Burrs in clockwise order round the sole.
    pub burrs: Vec<BurrPlan>,
    /// Stage wall times, ms.
    pub timings_ms: Timings,
}

/// The sole: class, score, keypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sole {
    /// Class of the matched template.
    pub class: String,
    /// With the segmentation network, its confidence in the finished mask (the class
    /// probability, the mask pixels' certainty and the share of the outline on a sharp
    /// edge of the photo); with classic segmentation, the IoU of the fitted template
    /// with the sole's mask.
    pub score: f64,
    /// KP1, pixels.
    pub center_px: [f64; 2],
    /// KP2, pixels.
    pub tip_px: [f64; 2],
    /// Whether the template's mirror image matched (the other foot).
    pub mirrored: bool,
}

/// Placement of the normalised template: `p_px = scale R(rotation) p + (dx, dy)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TemplatePose {
    /// Pixels per template unit (the template's bounding box has longest side 1).
    pub scale: f64,
    /// Rotation, degrees, clockwise on screen.
    pub rotation_deg: f64,
    /// Where the template's origin (its bounding-box centre) lands, pixels.
    pub dx_px: f64,
    /// See `dx_px`.
    pub dy_px: f64,
}

/// One burr and its waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BurrPlan {
    /// Index in clockwise order.
    pub id: usize,
    /// Pixels of the burr region.
    pub area_px: u64,
    /// Largest height above the fitted outline, pixels.
    pub height_px: f64,
    /// Waypoints in execution order.
    pub waypoints: Vec<WaypointPlan>,
}

/// One tool pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WaypointPlan {
    /// In the image, pixels.
    pub px: [f64; 2],
    /// Position in the robot base frame, mm.
    pub p_mm: [f64; 3],
    /// Orientation in the robot base frame, `[w, x, y, z]`.
    pub q_wxyz: [f64; 4],
}

/// Stage wall times, ms.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Loading templates and models, and decoding the photo beside them (not in `total`).
    pub load: f64,
    /// Segmentation and clean-up.
    pub segment: f64,
    /// Profile reconstruction.
    pub reconstruct: f64,
    /// The template match, choosing the class included.
    #[serde(rename = "match")]
    pub match_: f64,
    /// Burrs, NURBS, order and frames.
    pub path: f64,
    /// From the decoded image to the finished plan.
    pub total: f64,
}

impl PlanFile {
    /// The first number of the plan that is not finite (NaN or infinity), by its place
    /// (`burrs[0].waypoints[3].p_mm`); `None` where every one is. A cell must not be
    /// sent such a plan (JSON would carry it as `null`).
    pub fn first_non_finite(&self) -> Option<String> {
        let bad = |v: &[f64]| v.iter().any(|x| !x.is_finite());
        let s = &self.sole;
        let t = &self.template;
        for (name, v) in [
            ("sole.score", &[s.score][..]),
            ("sole.center_px", &s.center_px[..]),
            ("sole.tip_px", &s.tip_px[..]),
            ("poa", &[self.poa][..]),
            ("template", &[t.scale, t.rotation_deg, t.dx_px, t.dy_px][..]),
        ] {
            if bad(v) {
                return Some(name.to_owned());
            }
        }
        for (b, burr) in self.burrs.iter().enumerate() {
            if bad(&[burr.height_px]) {
                return Some(format!("burrs[{b}].height_px"));
            }
            for (k, w) in burr.waypoints.iter().enumerate() {
                for (name, v) in [("px", &w.px[..]), ("p_mm", &w.p_mm[..]), ("q_wxyz", &w.q_wxyz[..])] {
                    if bad(v) {
                        return Some(format!("burrs[{b}].waypoints[{k}].{name}"));
                    }
                }
            }
        }
        None
    }

    /// One row a waypoint: `burr,index,u,v,x_mm,y_mm,z_mm,qw,qx,qy,qz`.
    pub fn to_csv(&self) -> String {
        let mut s = String::from("burr,index,u,v,x_mm,y_mm,z_mm,qw,qx,qy,qz\n");
        for b in &self.burrs {
            for (i, w) in b.waypoints.iter().enumerate() {
                let [u, v] = w.px;
                let [x, y, z] = w.p_mm;
                let [qw, qx, qy, qz] = w.q_wxyz;
                let _ = writeln!(s, "{},{i},{u:.3},{v:.3},{x:.4},{y:.4},{z:.4},{qw:.6},{qx:.6},{qy:.6},{qz:.6}", b.id);
            }
        }
        s
    }

    /// A `geometry_msgs/PoseArray` in metres, frame `base_link`, every waypoint of every
    /// burr in order, as `ros2 topic pub /path geometry_msgs/msg/PoseArray "$(cat F)"`
    /// takes it.
    pub fn to_ros_yaml(&self) -> String {
        let mut s = String::from("header:\n  frame_id: base_link\nposes:\n");
        let n: usize = self.burrs.iter().map(|b| b.waypoints.len()).sum();
        if n == 0 {
            return "header:\n  frame_id: base_link\nposes: []\n".into();
        }
        for b in &self.burrs {
            for w in &b.waypoints {
                let [x, y, z] = w.p_mm.map(|v| v / 1000.0);
                let [qw, qx, qy, qz] = w.q_wxyz;
                let _ = writeln!(s, "- position: {{x: {x:.6}, y: {y:.6}, z: {z:.6}}}");
                let _ = writeln!(s, "  orientation: {{x: {qx:.6}, y: {qy:.6}, z: {qz:.6}, w: {qw:.6}}}");
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_number_is_found_by_its_place() {
        let w = WaypointPlan { px: [1.0, 2.0], p_mm: [1.0, 2.0, 3.0], q_wxyz: [1.0, 0.0, 0.0, 0.0] };
        let mut p = PlanFile {
            version: 1,
            image: "a.png".into(),
            sole: Sole {
                class: "sneaker".into(),
                score: 0.9,
                center_px: [1.0, 1.0],
                tip_px: [2.0, 2.0],
                mirrored: false,
            },
            poa: 0.5,
            template: TemplatePose { scale: 1.0, rotation_deg: 0.0, dx_px: 0.0, dy_px: 0.0 },
            burrs: vec![BurrPlan { id: 0, area_px: 3, height_px: 2.0, waypoints: vec![w.clone(), w] }],
            timings_ms: Timings { load: 0.0, segment: 0.0, reconstruct: 0.0, match_: 0.0, path: 0.0, total: 0.0 },
        };
        assert_eq!(p.first_non_finite(), None);
        p.burrs[0].waypoints[1].p_mm[2] = f64::INFINITY;
        assert_eq!(p.first_non_finite().as_deref(), Some("burrs[0].waypoints[1].p_mm"));
        p.poa = f64::NAN;
        assert_eq!(p.first_non_finite().as_deref(), Some("poa"));
    }
}
