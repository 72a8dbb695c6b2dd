//! Procedural surface colour and lighting: deterministic functions of the hit point.

use crate::style::{Lighting, Material, Texture};
use nalgebra::{Point3, Vector3};

/// SplitMix64: a fast, well-mixed hash for deterministic noise.
pub fn hash64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform number in [0, 1) from a hash.
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal sample from two hashes (Box-Muller).
pub fn gaussian(h: u64) -> f64 {
    let u1 = unit(hash64(h)).max(1e-12);
    let u2 = unit(hash64(h ^ 0x5555_5555_5555_5555));
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn lattice(ix: i64, iy: i64, iz: i64) -> f64 {
    let h = hash64(
        (ix as u64).wrapping_mul(0x8DA6_B343)
            ^ (iy as u64).wrapping_mul(0xD816_3841)
            ^ (iz as u64).wrapping_mul(0xCB1A_B31F),
    );
    unit(h)
}

/// Trilinear value noise in [0, 1).
pub fn value_noise(p: [f64; 3]) -> f64 {
    let f = [p[0].floor(), p[1].floor(), p[2].floor()];
    let t: Vec<f64> = (0..3)
        .map(|i| {
            let t = p[i] - f[i];
            t * t * (3.0 - 2.0 * t)
        })
        .collect();
    let (ix, iy, iz) = (f[0] as i64, f[1] as i64, f[2] as i64);
    let mut result = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { t[0] } else { 1.0 - t[0] })
                    * (if dy == 1 { t[1] } else { 1.0 - t[1] })
                    * (if dz == 1 { t[2] } else { 1.0 - t[2] });
                result += w * lattice(ix + dx, iy + dy, iz + dz);
            }
        }
    }
    result
}

fn scaled(p: &Point3<f64>, s: f64) -> [f64; 3] {
    [p.x * s, p.y * s, p.z * s]
}

/// Surface colour (linear RGB, 0..1) of a material at a point with the given normal, with the
/// material's posters and stains over it.
pub fn albedo(material: &Material, p: &Point3<f64>, normal: &Vector3<f64>) -> [f64; 3] {
    let colour = texture_albedo(material, p, normal);
    if material.detail > 0.0 { with_detail(colour, material.detail as f64, p, normal) } else { colour }
}

/// Posters on vertical faces (one in some 2.5 m cells, 1.1 to 1.9 m up) and grime stains:
/// colour that belongs to structure as much as to clutter.
fn with_detail(colour: [f64; 3], detail: f64, p: &Point3<f64>, normal: &Vector3<f64>) -> [f64; 3] {
    if normal.z.abs() < 0.3 {
        let along = if normal.x.abs() > normal.y.abs() { p.y } else { p.x };
        let cell = (along / 2.5).floor();
        let h = hash64((cell as i64 as u64).wrapping_mul(0x9E37_79B9) ^ ((normal.x.abs() > normal.y.abs()) as u64));
        let within = (along / 2.5 - cell) * 2.5;
        let (start, width) = (0.4 + 0.8 * unit(h), 0.5 + 0.4 * unit(hash64(h)));
        if unit(hash64(h ^ 1)) < 0.4 * detail && within > start && within < start + width && p.z > 1.1 && p.z < 1.9 {
            let hue = [unit(hash64(h ^ 2)), unit(hash64(h ^ 3)), unit(hash64(h ^ 4))];
            let band = ((p.z * 9.0 + along * 3.0).sin() > 0.3) as u8 as f64;
            return hue.map(|c| (0.1 + 0.8 * c) * (0.75 + 0.25 * band));
        }
    }
    let stain = value_noise(scaled(p, 1.3)) * 0.7 + value_noise(scaled(p, 7.0)) * 0.3;
    let grime = 1.0 - 0.45 * detail * (stain - 0.45).max(0.0);
    colour.map(|c| (c * grime).clamp(0.0, 1.0))
}

fn texture_albedo(material: &Material, p: &Point3<f64>, normal: &Vector3<f64>) -> [f64; 3] {
    let base = material.rgb.map(f64::from);
    let shade = |k: f64| base.map(|c| (c * k).clamp(0.0, 1.0));
    match material.texture {
        Texture::Plain { noise } => shade(1.0 + noise as f64 * 2.0 * (value_noise(scaled(p, 25.0)) - 0.5)),
        Texture::Concrete { blotch } => {
            let low = value_noise(scaled(p, 0.7)) * 0.6 + value_noise(scaled(p, 2.3)) * 0.4;
            let speckle = value_noise(scaled(p, 60.0));
            shade(1.0 + blotch as f64 * 2.0 * (low - 0.5) + 0.08 * (speckle - 0.5))
        }
        Texture::Tiles { size_m, grout } => {
            // Tile lines in the two axes most tangent to the surface.
            let axes: [usize; 2] = if normal.z.abs() > 0.7 {
                [0, 1]
            } else if normal.x.abs() > normal.y.abs() {
                [1, 2]
            } else {
                [0, 2]
            };
            let coords = [p.x, p.y, p.z];
            let size = size_m as f64;
            let near_line = axes.iter().any(|&a| {
                let f = (coords[a] / size).rem_euclid(1.0);
                !(0.03..=0.97).contains(&f)
            });
            let tile = [(coords[axes[0]] / size).floor(), (coords[axes[1]] / size).floor(), 0.0];
            let variation = 0.08 * (lattice(tile[0] as i64, tile[1] as i64, 7) - 0.5);
            if near_line {
                shade(1.0 - grout as f64 * 2.5)
            } else {
                shade(1.0 + variation + 0.03 * (value_noise(scaled(p, 30.0)) - 0.5))
            }
        }
        Texture::Stripes { period_m, width_m, rgb } => {
            let on_floor = normal.z.abs() > 0.7;
            let f = p.x.rem_euclid(period_m as f64);
            let grime = 1.0 + 0.15 * (value_noise(scaled(p, 1.5)) - 0.5) + 0.06 * (value_noise(scaled(p, 40.0)) - 0.5);
            if on_floor && f < width_m as f64 && (p.y.rem_euclid(10.0)) > 1.0 {
                rgb.map(|c| (c as f64 * grime).clamp(0.0, 1.0))
            } else {
                shade(grime)
            }
        }
        Texture::Wood { rings_per_m } => {
            let warp = 0.4 * value_noise(scaled(p, 3.0));
            let rings = (rings_per_m as f64 * (p.x + p.y * 0.3 + warp) * std::f64::consts::TAU).sin();
            shade(0.88 + 0.12 * rings + 0.05 * (value_noise(scaled(p, 50.0)) - 0.5))
        }
    }
}

/// Light reaching a surface point: ambient plus Lambertian ceiling lamps with soft falloff
/// (no shadows). `normal` faces the viewer.
pub fn irradiance(lighting: &Lighting, lamps: &[Point3<f64>], p: &Point3<f64>, normal: &Vector3<f64>) -> f64 {
    let mut light = lighting.ambient as f64;
    for lamp in lamps {
        let to_lamp = lamp - p;
        let d2 = to_lamp.norm_squared();
        if d2 > 225.0 {
            continue;
        }
        let cos = normal.dot(&to_lamp) / d2.sqrt().max(1e-6);
        if cos > 0.0 {
            light += lighting.lamp_power as f64 * cos / (1.0 + d2 / 6.0);
        }
    }
    light
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_in_range() {
        for i in 0..1000 {
            let p = [i as f64 * 0.37, i as f64 * -0.11, 0.5];
            let v = value_noise(p);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, value_noise(p));
        }
        let mean: f64 = (0..10_000).map(gaussian).sum::<f64>() / 10_000.0;
        assert!(mean.abs() < 0.05);
    }
}
