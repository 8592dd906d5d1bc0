//! The tool's geometry the refinements use (its lathe profile, hook and TCP) and the
//! refinements of a pose on the frame: on the silhouette, the roll and the tip on the
//! foreground.

use super::*;

/// How far the blade goes on past [`TOOL_LATHE`]'s end, mm (to the hook's top at 152).
pub const TOOL_BEYOND_MM: f64 = 16.0;

/// The tool's handle and shaft, the body of revolution [`geom::tool::silhouette`] refines a
/// pose on: `(z, r)` of its profile from the handle's rounded end to 137 mm
/// ([`geom::tool::PROFILE`], the lathe `synth::tool` renders, but its last point). With the shaft the body is 137 mm long
/// instead of 100, which reads its tilt better (docs/experiments.md,
/// "models::pose::TOOL_LATHE").
pub const TOOL_LATHE: &[(f64, f64)] = geom::tool::PROFILE.split_at(12).0;

/// The hook at the shaft's end (`synth::tool`'s blade, 3.2 mm wide): its centre line,
/// straight on from the shaft to 146 mm, then an arc of radius 6 mm about `(6, 0, 146)`
/// curling towards `+x` over 1.35 half turns to the tip (the TCP), model coordinates, mm.
pub fn tool_hook_line() -> [[f64; 3]; 18] {
    std::array::from_fn(|i| {
        if i == 0 {
            return [0.0, 0.0, 138.0];
        }
        let a = std::f64::consts::PI * (1.0 - 1.35 * (i - 1) as f64 / 16.0);
        [6.0 + 6.0 * a.cos(), 0.0, 146.0 + 6.0 * a.sin()]
    })
}

/// The pose refined on a foreground mask of the tool (a frame over a photo of the scene
/// without it): turned about the camera ray to the heading, and moved across the view,
/// at which the handle's end and the shaft (from 96 mm) best overlap the mask
/// ([`geom::tool::roll::refine`], shifts up to 8 px), then turned about its own axis to
/// the roll, and moved again, at which the hook of [`tool_hook_line`] on the shaft (from
/// 100.5 mm) does (the same, by roll; the whole shaft, not its last 20 mm alone:
/// docs/experiments.md, "models::pose::refine_roll_on_foreground"). Each step keeps the
/// pose as it was where it finds nothing. The score kept.
pub fn refine_roll_on_foreground(pose: Pose, fg: &geom::mask::Mask, k: [f64; 4]) -> Pose {
    let line = tool_hook_line();
    let (mut r, mut t) = pose.rt();
    let body = geom::tool::roll::Hook { centre: &[], half_width_mm: 0.0, body: &TOOL_LATHE[6..] };
    if let Some(f) = geom::tool::roll::refine(fg, &body, &r, &t, k, 8, geom::tool::roll::Search::Heading) {
        (r, t) = (f.r, f.t);
    }
    let hook = geom::tool::roll::Hook { centre: &line, half_width_mm: 1.6, body: &TOOL_LATHE[8..] };
    if let Some(f) = geom::tool::roll::refine(fg, &hook, &r, &t, k, 8, geom::tool::roll::Search::Roll) {
        (r, t) = (f.r, f.t);
    }
    Pose::from_rt(pose.score, &r, &t)
}

/// The blade's tip, the TCP, in model coordinates, mm (`tool.json`'s `tcp_in_model_mm`).
pub const TOOL_TCP_MM: [f64; 3] = [8.7239, 0.0, 140.654];

/// The pose with its blade's tip moved to `at` (camera frame, mm: where a tool at work
/// touches the part), then turned about the tip to the heading and tilt at which the
/// whole handle and shaft ([`TOOL_LATHE`]) best overlap the foreground mask
/// ([`geom::tool::roll::pin`]: the handle's far end, 140 mm from the tip, reads the tilt that
/// the widths of the handle's image read poorly), then turned about its axis to the roll
/// at which the hook fits (as in [`refine_roll_on_foreground`], shifts up to 2 px: a roll
/// found before the tilt is corrected is off), and pinned and turned again. Each step keeps the pose as it was where it finds
/// nothing; the score kept.
pub fn pin_on_foreground(pose: Pose, fg: &geom::mask::Mask, k: [f64; 4], at: &nalgebra::Vector3<f64>) -> Pose {
    let tip = nalgebra::Vector3::from(TOOL_TCP_MM);
    let line = tool_hook_line();
    let hook = geom::tool::roll::Hook { centre: &line, half_width_mm: 1.6, body: &TOOL_LATHE[8..] };
    let (mut r, mut t) = pose.rt();
    let pin = |r: &nalgebra::Matrix3<f64>| geom::tool::roll::pin(fg, TOOL_LATHE, r, k, &tip, at);
    if let Some(f) = pin(&r) {
        (r, t) = (f.r, f.t);
        if let Some(f) = geom::tool::roll::refine(fg, &hook, &r, &t, k, 2, geom::tool::roll::Search::Roll) {
            (r, t) = (f.r, f.t);
        }
        if let Some(f) = pin(&r) {
            (r, t) = (f.r, f.t);
        }
    }
    Pose::from_rt(pose.score, &r, &t)
}

/// A pose of the tool refined on the silhouette of its handle and shaft
/// ([`geom::tool::silhouette::refine_pose`] on [`TOOL_LATHE`], placing the axis point 50 mm
/// along it): the depth, the position along the axis and the tilt out of the image
/// from the widths of the handle's image, the roll kept; the score kept. The pose as it
/// was where no handle is found along it (end-on, hidden, too small).
pub fn refine_on_silhouette(pose: Pose, photo: super::Photo) -> Pose {
    refine_on_silhouette_tilted(pose, photo, geom::tool::silhouette::Tilt::Either)
}

/// [`refine_on_silhouette`] with the tilt's sign given ([`geom::tool::silhouette::Tilt`]).
pub fn refine_on_silhouette_tilted(pose: Pose, photo: super::Photo, tilt: geom::tool::silhouette::Tilt) -> Pose {
    refine_on_silhouette_fit(pose, photo, tilt).0
}

/// [`refine_on_silhouette_tilted`] with what the fit found (how many stations saw the
/// body's edges and how far they were from its silhouette: [`geom::tool::silhouette::Refined`]),
/// `None` where it refined nothing.
pub fn refine_on_silhouette_fit(
    pose: Pose,
    (rgb, (w, h), k): super::Photo,
    tilt: geom::tool::silhouette::Tilt,
) -> (Pose, Option<geom::tool::silhouette::Refined>) {
    let frame = geom::tool::silhouette::Frame { rgb, width: w, height: h };
    let lathe = geom::tool::silhouette::Lathe { profile: TOOL_LATHE, beyond_mm: TOOL_BEYOND_MM };
    let (r, t) = pose.rt();
    match geom::tool::silhouette::refine_pose(&frame, &lathe, &r, &t, k, 50.0, tilt) {
        Some(f) => (Pose::from_rt(pose.score, &f.r, &f.t), Some(f)),
        None => (pose, None),
    }
}
