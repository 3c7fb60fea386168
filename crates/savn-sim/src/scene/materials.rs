//! Acoustic and visual surface materials.
//!
//! Absorption and scattering are given per octave band (125 Hz ... 8 kHz, [`BANDS_HZ`]); the
//! values of the built-in table are typical published coefficients (e.g. the tables collected
//! in Vorländer, *Auralization*, App. A, and the pyroomacoustics material database). The soft
//! furnishings that make a furnished room sound furnished come from that table (Vorländer,
//! *Auralization*, 2008, App. A, as in pyroomacoustics' `materials.json`; 8 kHz = 4 kHz where
//! the table stops there): `upholstery` (empty chairs upholstered with cloth), `curtain` (cotton
//! curtains 0.5 kg/m2 draped to 3/4 area, 130 mm from the wall), `carpet_felt` (carpet
//! 1.35 kg/m2 on hair felt or foam rubber) and `wood_floor_rug` (a wood floor half covered by
//! such a rug, area-weighted). See `docs/acoustics.md` for the calibration they serve.
//! `transmission_db` is the wall's sound transmission loss, averaged over bands, used for
//! sound passing through a wall.

use serde::{Deserialize, Serialize};

/// Octave band centre frequencies in hertz.
pub const BANDS_HZ: [f64; 7] = [125.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0];
/// Number of octave bands.
pub const NUM_BANDS: usize = BANDS_HZ.len();

/// One surface material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Unique name, referenced by walls, boxes, floors and ceilings.
    pub name: String,
    /// Energy absorption coefficient per octave band, each in [0, 1].
    pub absorption: [f64; NUM_BANDS],
    /// Scattering coefficient per octave band, each in [0, 1].
    pub scattering: [f64; NUM_BANDS],
    /// Transmission loss through a wall of this material, in dB (>= 0).
    pub transmission_db: f64,
    /// Base display colour (sRGB) for the renderer.
    pub color: [u8; 3],
}

impl Material {
    fn new(
        name: &str,
        absorption: [f64; NUM_BANDS],
        scattering: [f64; NUM_BANDS],
        transmission_db: f64,
        color: [u8; 3],
    ) -> Self {
        Material {
            name: name.to_string(),
            absorption,
            scattering,
            transmission_db,
            color,
        }
    }

    /// A material with the same absorption and scattering in every band.
    pub fn uniform(name: &str, absorption: f64, scattering: f64, color: [u8; 3]) -> Self {
        Material::new(
            name,
            [absorption; NUM_BANDS],
            [scattering; NUM_BANDS],
            40.0,
            color,
        )
    }

    /// Checks ranges; `field` prefixes the reported field path.
    pub(crate) fn check(&self, field: &str) -> Result<(), (String, String)> {
        if self.name.is_empty() {
            return Err((format!("{field}.name"), "expected a non-empty name".into()));
        }
        for (key, vals) in [
            ("absorption", &self.absorption),
            ("scattering", &self.scattering),
        ] {
            for (b, v) in vals.iter().enumerate() {
                if !(0.0..=1.0).contains(v) {
                    return Err((
                        format!("{field}.{key}[{b}]"),
                        format!("expected a coefficient in [0, 1], got {v}"),
                    ));
                }
            }
        }
        if !(self.transmission_db >= 0.0 && self.transmission_db.is_finite()) {
            return Err((
                format!("{field}.transmission_db"),
                format!(
                    "expected a finite loss >= 0 dB, got {}",
                    self.transmission_db
                ),
            ));
        }
        Ok(())
    }
}

/// The built-in material table.
pub fn builtin_materials() -> Vec<Material> {
    let s_smooth = [0.05, 0.05, 0.05, 0.07, 0.10, 0.12, 0.15];
    let s_furn = [0.10, 0.15, 0.20, 0.30, 0.40, 0.50, 0.55];
    vec![
        Material::new(
            "plaster",
            [0.01, 0.02, 0.02, 0.03, 0.04, 0.05, 0.05],
            s_smooth,
            45.0,
            [226, 220, 208],
        ),
        Material::new(
            "drywall",
            [0.29, 0.10, 0.05, 0.04, 0.07, 0.09, 0.09],
            s_smooth,
            35.0,
            [214, 210, 200],
        ),
        Material::new(
            "brick",
            [0.03, 0.03, 0.03, 0.04, 0.05, 0.07, 0.07],
            [0.10, 0.12, 0.15, 0.20, 0.25, 0.30, 0.30],
            50.0,
            [170, 90, 70],
        ),
        Material::new(
            "concrete",
            [0.01, 0.01, 0.02, 0.02, 0.02, 0.03, 0.03],
            s_smooth,
            55.0,
            [150, 150, 150],
        ),
        Material::new(
            "glass",
            [0.35, 0.25, 0.18, 0.12, 0.07, 0.04, 0.04],
            [0.05; NUM_BANDS],
            28.0,
            [160, 200, 220],
        ),
        Material::new(
            "wood_panel",
            [0.14, 0.10, 0.06, 0.08, 0.10, 0.10, 0.10],
            s_smooth,
            25.0,
            [150, 105, 60],
        ),
        Material::new(
            "tile",
            [0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02],
            s_smooth,
            50.0,
            [200, 205, 210],
        ),
        Material::new(
            "carpet",
            [0.02, 0.06, 0.14, 0.37, 0.60, 0.65, 0.65],
            [0.10, 0.10, 0.15, 0.20, 0.25, 0.30, 0.30],
            40.0,
            [120, 95, 80],
        ),
        Material::new(
            "wood_floor",
            [0.15, 0.11, 0.10, 0.07, 0.06, 0.07, 0.07],
            s_smooth,
            40.0,
            [175, 130, 85],
        ),
        Material::new(
            "ceiling_plaster",
            [0.01, 0.02, 0.02, 0.03, 0.04, 0.05, 0.05],
            s_smooth,
            45.0,
            [240, 240, 236],
        ),
        Material::new(
            "acoustic_tile",
            [0.50, 0.70, 0.60, 0.70, 0.70, 0.50, 0.50],
            [0.10, 0.15, 0.20, 0.25, 0.30, 0.35, 0.35],
            20.0,
            [235, 235, 230],
        ),
        Material::new(
            "fabric",
            [0.35, 0.45, 0.57, 0.61, 0.59, 0.62, 0.62],
            s_furn,
            10.0,
            [90, 110, 150],
        ),
        Material::new(
            "upholstery",
            [0.44, 0.60, 0.77, 0.89, 0.82, 0.70, 0.70],
            s_furn,
            10.0,
            [95, 110, 145],
        ),
        Material::new(
            "curtain",
            [0.30, 0.45, 0.65, 0.56, 0.59, 0.71, 0.71],
            s_furn,
            5.0,
            [150, 75, 80],
        ),
        Material::new(
            "carpet_felt",
            [0.08, 0.24, 0.57, 0.69, 0.71, 0.73, 0.73],
            [0.10, 0.10, 0.15, 0.20, 0.25, 0.30, 0.30],
            40.0,
            [115, 95, 85],
        ),
        Material::new(
            "wood_floor_rug",
            [0.115, 0.175, 0.335, 0.38, 0.385, 0.40, 0.40],
            s_smooth,
            40.0,
            [170, 125, 85],
        ),
        Material::new(
            "wood",
            [0.10, 0.07, 0.05, 0.05, 0.05, 0.05, 0.05],
            s_furn,
            20.0,
            [125, 85, 50],
        ),
        Material::new(
            "metal",
            [0.01, 0.01, 0.01, 0.02, 0.02, 0.02, 0.02],
            s_furn,
            40.0,
            [190, 195, 200],
        ),
        Material::new(
            "ceramic",
            [0.01, 0.01, 0.01, 0.01, 0.02, 0.02, 0.02],
            s_furn,
            40.0,
            [245, 245, 245],
        ),
    ]
}
