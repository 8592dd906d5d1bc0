//! Type aliases used everywhere in the crate (one place, as parry does).

/// The scalar of all continuous geometry.
pub type Real = f64;
/// A point in pixel space (`u`, `v`) or on the working plane (mm).
pub type Point = nalgebra::Point2<Real>;
/// A displacement in pixel space or on the working plane.
pub type Vector = nalgebra::Vector2<Real>;
/// A point in 3D (camera or robot base frame, mm).
pub type Point3 = nalgebra::Point3<Real>;
/// A homogeneous rigid transform (4x4, mm).
pub type Matrix4 = nalgebra::Matrix4<Real>;
