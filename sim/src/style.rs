//! The four kinds of building planloc simulates, and how they look.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    /// A wide underground hall with pillars and parked cars: light clutter.
    Garage,
    /// Unfinished rooms with piles, scaffolding and workers: dense clutter.
    Construction,
    /// Rooms off a corridor with desks, chairs and shelves: heavy clutter.
    Office,
    /// Many small furnished rooms in warm colours: the pretraining set (stands in for NYU-Depth v2).
    Source,
}

impl Style {
    pub const ALL: [Style; 4] = [Style::Garage, Style::Construction, Style::Office, Style::Source];

    pub fn name(self) -> &'static str {
        match self {
            Style::Garage => "garage",
            Style::Construction => "construction",
            Style::Office => "office",
            Style::Source => "source",
        }
    }
}

impl fmt::Display for Style {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown building style {0:?} (choose garage, construction, office or source)")]
pub struct UnknownStyle(pub String);

impl FromStr for Style {
    type Err = UnknownStyle;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Style::ALL.into_iter().find(|style| style.name() == s).ok_or_else(|| UnknownStyle(s.to_owned()))
    }
}

/// Surface texture, computed from the hit point in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Texture {
    /// Base colour with fine noise of this amplitude.
    Plain { noise: f32 },
    /// Blotchy concrete: low-frequency patches plus speckle.
    Concrete { blotch: f32 },
    /// Square floor tiles with darker grout.
    Tiles { size_m: f32, grout: f32 },
    /// Painted stripes (parking bays) along x with this period, in the given colour.
    Stripes { period_m: f32, width_m: f32, rgb: [f32; 3] },
    /// Wood grain along x.
    Wood { rings_per_m: f32 },
}

/// How light and LiDAR beams meet a surface.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Optics {
    /// Everything stops at the surface.
    #[default]
    Opaque,
    /// The camera sees through (faintly tinted); a beam returns only near normal incidence.
    Glass,
    /// The camera and the beam are reflected.
    Mirror,
}

/// How a surface looks: linear RGB albedo in 0..1, a texture and a LiDAR reflectivity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub rgb: [f32; 3],
    pub texture: Texture,
    pub reflectivity: f32,
    #[serde(default)]
    pub optics: Optics,
    /// Posters and stains over the texture, 0 (none) to 1 (realism's detailed textures).
    #[serde(default)]
    pub detail: f32,
}

impl Material {
    pub const fn new(rgb: [f32; 3], texture: Texture) -> Material {
        Material { rgb, texture, reflectivity: 0.5, optics: Optics::Opaque, detail: 0.0 }
    }
}

/// Lighting and camera response of a style.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    /// Light colour (white balance), linear RGB.
    pub light_rgb: [f32; 3],
    /// Uniform light reaching every surface.
    pub ambient: f32,
    /// Relative strength of the ceiling lamps (normalised so the floor gets about 1).
    pub lamp_power: f32,
    /// Lamp grid spacing, metres.
    pub lamp_spacing_m: f64,
    /// Exposure multiplier before gamma.
    pub exposure: f32,
    /// Std of the per-pixel sensor noise, in 8-bit counts.
    pub noise_std: f32,
}

/// Palette of one style: materials for structure, and for clutter to pick from.
pub struct Palette {
    pub floor: Material,
    pub wall: Material,
    pub ceiling: Material,
    pub pillar: Material,
    pub clutter: Vec<Material>,
    pub lighting: Lighting,
}

const fn plain(rgb: [f32; 3], noise: f32) -> Material {
    Material::new(rgb, Texture::Plain { noise })
}

pub fn palette(style: Style) -> Palette {
    match style {
        Style::Garage => Palette {
            floor: Material::new(
                [0.35, 0.35, 0.36],
                Texture::Stripes { period_m: 2.5, width_m: 0.12, rgb: [0.8, 0.7, 0.15] },
            ),
            wall: Material::new([0.55, 0.55, 0.53], Texture::Concrete { blotch: 0.12 }),
            ceiling: Material::new([0.6, 0.6, 0.6], Texture::Concrete { blotch: 0.08 }),
            pillar: Material::new([0.62, 0.6, 0.55], Texture::Concrete { blotch: 0.1 }),
            clutter: vec![
                plain([0.6, 0.05, 0.05], 0.02),
                plain([0.05, 0.12, 0.45], 0.02),
                plain([0.8, 0.8, 0.82], 0.02),
                plain([0.08, 0.08, 0.08], 0.02),
                plain([0.4, 0.42, 0.45], 0.03),
                plain([0.9, 0.5, 0.05], 0.03),
            ],
            lighting: Lighting {
                light_rgb: [0.95, 1.0, 1.05],
                ambient: 0.25,
                lamp_power: 1.0,
                lamp_spacing_m: 6.0,
                exposure: 1.1,
                noise_std: 3.0,
            },
        },
        Style::Construction => Palette {
            floor: Material::new([0.5, 0.48, 0.44], Texture::Concrete { blotch: 0.25 }),
            wall: Material::new([0.62, 0.6, 0.56], Texture::Concrete { blotch: 0.2 }),
            ceiling: Material::new([0.55, 0.54, 0.52], Texture::Concrete { blotch: 0.2 }),
            pillar: Material::new([0.6, 0.58, 0.54], Texture::Concrete { blotch: 0.2 }),
            clutter: vec![
                plain([0.85, 0.45, 0.05], 0.05),
                Material::new([0.55, 0.4, 0.22], Texture::Wood { rings_per_m: 12.0 }),
                plain([0.2, 0.3, 0.6], 0.04),
                plain([0.75, 0.7, 0.1], 0.05),
                plain([0.3, 0.3, 0.3], 0.06),
                Material::new([0.45, 0.42, 0.38], Texture::Concrete { blotch: 0.3 }),
            ],
            lighting: Lighting {
                light_rgb: [1.1, 0.98, 0.82],
                ambient: 0.22,
                lamp_power: 1.0,
                lamp_spacing_m: 5.0,
                exposure: 1.0,
                noise_std: 4.0,
            },
        },
        Style::Office => Palette {
            floor: Material::new([0.32, 0.34, 0.4], Texture::Tiles { size_m: 0.5, grout: 0.1 }),
            wall: plain([0.85, 0.85, 0.82], 0.015),
            ceiling: Material::new([0.9, 0.9, 0.9], Texture::Tiles { size_m: 0.6, grout: 0.15 }),
            pillar: plain([0.8, 0.8, 0.78], 0.015),
            clutter: vec![
                Material::new([0.6, 0.45, 0.3], Texture::Wood { rings_per_m: 20.0 }),
                plain([0.15, 0.15, 0.17], 0.02),
                plain([0.7, 0.72, 0.75], 0.02),
                plain([0.2, 0.35, 0.55], 0.03),
                plain([0.2, 0.45, 0.2], 0.05),
                plain([0.55, 0.15, 0.12], 0.03),
            ],
            lighting: Lighting {
                light_rgb: [1.0, 1.0, 1.0],
                ambient: 0.35,
                lamp_power: 1.0,
                lamp_spacing_m: 3.0,
                exposure: 1.0,
                noise_std: 2.5,
            },
        },
        Style::Source => Palette {
            floor: Material::new([0.55, 0.36, 0.2], Texture::Wood { rings_per_m: 8.0 }),
            wall: plain([0.9, 0.8, 0.62], 0.02),
            ceiling: plain([0.95, 0.93, 0.88], 0.01),
            pillar: plain([0.85, 0.75, 0.6], 0.02),
            clutter: vec![
                plain([0.7, 0.2, 0.25], 0.03),
                plain([0.25, 0.5, 0.35], 0.03),
                Material::new([0.5, 0.3, 0.15], Texture::Wood { rings_per_m: 15.0 }),
                plain([0.85, 0.75, 0.5], 0.03),
                plain([0.35, 0.3, 0.6], 0.03),
                plain([0.9, 0.9, 0.85], 0.02),
            ],
            lighting: Lighting {
                light_rgb: [1.15, 1.0, 0.78],
                ambient: 0.3,
                lamp_power: 1.0,
                lamp_spacing_m: 2.5,
                exposure: 1.1,
                noise_std: 2.0,
            },
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn styles_parse_by_name_and_unknown_names_are_refused() {
        for style in Style::ALL {
            assert_eq!(style.name().parse::<Style>(), Ok(style));
        }
        assert_eq!("castle".parse::<Style>(), Err(UnknownStyle("castle".into())));
    }
}
