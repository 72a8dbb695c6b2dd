//! The one place where nalgebra `f64` meets parry3d's `f32` glam types.
//!
//! parry3d 0.31 is built on glam (through `glamx`), in `f32`. Callers only ever see nalgebra
//! `f64`; coordinates are shifted by an origin near the mesh before narrowing so that `f32`
//! keeps sub-millimetre precision for buildings far from the world origin.

use nalgebra::{Point3, Vector3};
use parry3d::math::Vector as PVec;

/// `p - origin`, narrowed to `f32`.
pub(crate) fn point_to_parry(p: &Point3<f64>, origin: &Vector3<f64>) -> PVec {
    let v = p.coords - origin;
    PVec::new(v.x as f32, v.y as f32, v.z as f32)
}

pub(crate) fn vector_to_parry(v: &Vector3<f64>) -> PVec {
    PVec::new(v.x as f32, v.y as f32, v.z as f32)
}
