//! The world's style: the ranges from which every drive draws its traffic, people, scenery, road
//! surface, light and weather (domain randomisation). [`WorldStyle::varied`] (the default) gives a
//! broad training distribution; [`WorldStyle::classic`] reproduces groco's original look bit for bit.
//!
//! Each aspect draws from its own seeded stream ([`super::rng::Rng::stream`], streams ≥ 16), so a
//! range that is zero draws nothing and leaves the other aspects — and the classic look — unchanged.
//! The ground stays the exact plane z = 0 under every style (the ground prior's assumption).

/// A closed range `[lo, hi]`; a drive draws uniformly from it.
pub type Span = (f64, f64);

/// Traffic: how close, how many and how large the other vehicles are.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrafficStyle {
    /// Chance that a drive has a vehicle close ahead in the ego lane (stop-and-go following).
    pub close_lead_prob: f64,
    /// Gap (m, bumper to camera) of that close lead vehicle, varied smoothly along the drive.
    pub close_lead_gap_m: Span,
    /// Chance that the close lead vehicle heads a queue of further vehicles (2–4 more) ahead of it.
    pub queue_prob: f64,
    /// Chance that a drive has vehicles beside the camera (adjacent lanes, abreast ±10 m).
    pub beside_prob: f64,
    /// Share of heavy vehicles (vans, box trucks, buses, tractor-trailers) among all vehicles,
    /// moving and parked.
    pub heavy_share: f64,
    /// Extra moving vehicles (oncoming and same-direction) beyond the classic 0–4.
    pub extra_movers: (usize, usize),
}

/// People on the sidewalks and the road's edge.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PeopleStyle {
    /// Pedestrians per 100 m of sidewalk (each side), drawn per drive from this range.
    pub pedestrians_per_100m: Span,
    /// Cyclists per 100 m of road (riding near the road edge), drawn per drive.
    pub cyclists_per_100m: Span,
}

/// Scenery beside and above the road.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneryStyle {
    /// Trees per 100 m along each sidewalk, drawn per drive.
    pub trees_per_100m: Span,
    /// Chance that a side has a hedge along the back of the sidewalk (in building gaps).
    pub hedge_prob: f64,
    /// Chance that a side has a fence or low wall along the back of the sidewalk.
    pub fence_prob: f64,
    /// Chance that a drive passes under an overpass or bridge (deck and piers off the road).
    pub overpass_prob: f64,
}

/// The road surface.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoadStyle {
    /// Chance that the road has no lane markings at all.
    pub no_markings_prob: f64,
    /// Chance that the road is paved with cobbles / setts.
    pub cobble_prob: f64,
    /// Repair patches (darker / lighter asphalt rectangles) per 100 m, drawn per drive.
    pub patches_per_100m: Span,
    /// Dark wet / puddle areas per 100 m, drawn per drive.
    pub puddles_per_100m: Span,
    /// Asphalt brightness multiplier, drawn per drive.
    pub asphalt_tone: Span,
}

/// Sun, sky and atmosphere.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightStyle {
    /// Sun elevation (degrees above the horizon), drawn per drive.
    pub sun_elevation_deg: Span,
    /// Cast shadows of buildings, trees, vehicles, people and furniture on the ground and objects.
    pub shadows: bool,
    /// Chance of an overcast drive (no direct sun, no shadows, flat light).
    pub overcast_prob: f64,
    /// Chance of a foggy drive; its visibility (m, where contrast falls to 5 %) from `fog_visibility_m`.
    pub fog_prob: f64,
    pub fog_visibility_m: Span,
    /// Chance of a dusk drive (low warm sun, dim light).
    pub dusk_prob: f64,
}

/// The camera's sensor and image pipeline, applied to each rendered frame (after ray casting, so
/// depth and classes are unaffected).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorStyle {
    /// Exposure offset (stops), drawn per drive, with a small per-frame flicker of `exposure_jitter_ev`.
    pub exposure_ev: Span,
    pub exposure_jitter_ev: f64,
    /// Largest white-balance gain deviation per channel (0.1 = gains in 0.9..1.1), per drive.
    pub white_balance: f64,
    /// Gaussian read noise σ (in 0..255 grey levels), drawn per drive.
    pub noise_sigma: Span,
    /// Chance that a drive is blurred (defocus / motion), with a Gaussian σ (px of the written frame) from `blur_px`.
    pub blur_prob: f64,
    pub blur_px: Span,
    /// Vignetting strength (brightness lost at the image corners), drawn per drive.
    pub vignetting: Span,
    /// Chance that a drive's frames are JPEG-compressed, at a quality from `jpeg_quality`.
    pub jpeg_prob: f64,
    pub jpeg_quality: (u8, u8),
}

/// Per-drive jitter of the camera mount and intrinsics around the rig (`groco synth --preset`, applied by the writer);
/// explicit `--camera-height[-range]`, `--pitch[-range]`, `--roll[-range]`, `--fx`.. take precedence.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraStyle {
    /// Added to the rig's height (m).
    pub height_offset_m: Span,
    /// Added to the rig's pitch and roll (degrees).
    pub pitch_offset_deg: Span,
    pub roll_offset_deg: Span,
    /// Multiplies fx and fy.
    pub focal_scale: Span,
    /// Principal point offset as a fraction of the image width (cx) and height (cy).
    pub principal_offset: Span,
}

/// Every range a drive draws from. `Default` is [`WorldStyle::varied`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldStyle {
    pub traffic: TrafficStyle,
    pub people: PeopleStyle,
    pub scenery: SceneryStyle,
    pub road: RoadStyle,
    pub light: LightStyle,
    pub sensor: SensorStyle,
    pub camera: CameraStyle,
}

impl Default for WorldStyle {
    fn default() -> Self {
        Self::varied()
    }
}

impl Default for TrafficStyle {
    fn default() -> Self {
        WorldStyle::varied().traffic
    }
}
impl Default for PeopleStyle {
    fn default() -> Self {
        WorldStyle::varied().people
    }
}
impl Default for SceneryStyle {
    fn default() -> Self {
        WorldStyle::varied().scenery
    }
}
impl Default for RoadStyle {
    fn default() -> Self {
        WorldStyle::varied().road
    }
}
impl Default for LightStyle {
    fn default() -> Self {
        WorldStyle::varied().light
    }
}
impl Default for SensorStyle {
    fn default() -> Self {
        WorldStyle::varied().sensor
    }
}
impl Default for CameraStyle {
    fn default() -> Self {
        WorldStyle::varied().camera
    }
}

/// Named styles of `groco synth --style`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StylePreset {
    /// groco's original world (no close traffic, cars only, no people or trees, sunny, no shadows,
    /// a clean sensor, the rig exactly as given).
    Classic,
    /// Broad domain randomisation for training models that transfer (the default).
    Varied,
    /// Another broad distribution with other ranges (denser heavy traffic, more bad weather and
    /// sensor degradation), for evaluating transfer to a world of another style.
    Harsh,
}

impl StylePreset {
    pub fn style(self) -> WorldStyle {
        match self {
            StylePreset::Classic => WorldStyle::classic(),
            StylePreset::Varied => WorldStyle::varied(),
            StylePreset::Harsh => WorldStyle::harsh(),
        }
    }
}

impl WorldStyle {
    /// groco's original look: every range zero; renders bit-identical to the world before styles.
    pub fn classic() -> Self {
        Self {
            traffic: TrafficStyle {
                close_lead_prob: 0.0,
                close_lead_gap_m: (3.0, 8.0),
                queue_prob: 0.0,
                beside_prob: 0.0,
                heavy_share: 0.0,
                extra_movers: (0, 0),
            },
            people: PeopleStyle { pedestrians_per_100m: (0.0, 0.0), cyclists_per_100m: (0.0, 0.0) },
            scenery: SceneryStyle { trees_per_100m: (0.0, 0.0), hedge_prob: 0.0, fence_prob: 0.0, overpass_prob: 0.0 },
            road: RoadStyle {
                no_markings_prob: 0.0,
                cobble_prob: 0.0,
                patches_per_100m: (0.0, 0.0),
                puddles_per_100m: (0.0, 0.0),
                asphalt_tone: (1.0, 1.0),
            },
            light: LightStyle {
                sun_elevation_deg: (25.0, 60.0),
                shadows: false,
                overcast_prob: 0.0,
                fog_prob: 0.0,
                fog_visibility_m: (150.0, 600.0),
                dusk_prob: 0.0,
            },
            sensor: SensorStyle {
                exposure_ev: (0.0, 0.0),
                exposure_jitter_ev: 0.0,
                white_balance: 0.0,
                noise_sigma: (0.0, 0.0),
                blur_prob: 0.0,
                blur_px: (0.5, 1.5),
                vignetting: (0.0, 0.0),
                jpeg_prob: 0.0,
                jpeg_quality: (60, 95),
            },
            camera: CameraStyle {
                height_offset_m: (0.0, 0.0),
                pitch_offset_deg: (0.0, 0.0),
                roll_offset_deg: (0.0, 0.0),
                focal_scale: (1.0, 1.0),
                principal_offset: (0.0, 0.0),
            },
        }
    }

    /// Broad ranges: close and heavy traffic on most drives, people, trees, fences, overpasses,
    /// varied road surfaces, shadows, some overcast / fog / dusk, a varied sensor and mount.
    pub fn varied() -> Self {
        Self {
            traffic: TrafficStyle {
                close_lead_prob: 0.5,
                close_lead_gap_m: (3.0, 8.0),
                queue_prob: 0.5,
                beside_prob: 0.4,
                heavy_share: 0.3,
                extra_movers: (0, 4),
            },
            people: PeopleStyle { pedestrians_per_100m: (0.0, 6.0), cyclists_per_100m: (0.0, 1.5) },
            scenery: SceneryStyle { trees_per_100m: (0.0, 8.0), hedge_prob: 0.3, fence_prob: 0.3, overpass_prob: 0.15 },
            road: RoadStyle {
                no_markings_prob: 0.2,
                cobble_prob: 0.1,
                patches_per_100m: (0.0, 4.0),
                puddles_per_100m: (0.0, 2.0),
                asphalt_tone: (0.7, 1.3),
            },
            light: LightStyle {
                sun_elevation_deg: (10.0, 65.0),
                shadows: true,
                overcast_prob: 0.25,
                fog_prob: 0.1,
                fog_visibility_m: (150.0, 600.0),
                dusk_prob: 0.1,
            },
            sensor: SensorStyle {
                exposure_ev: (-0.7, 0.5),
                exposure_jitter_ev: 0.05,
                white_balance: 0.08,
                noise_sigma: (0.0, 4.0),
                blur_prob: 0.2,
                blur_px: (0.5, 1.5),
                vignetting: (0.0, 0.3),
                jpeg_prob: 0.3,
                jpeg_quality: (60, 95),
            },
            camera: CameraStyle {
                height_offset_m: (-0.3, 0.5),
                pitch_offset_deg: (-3.0, 1.5),
                roll_offset_deg: (-1.5, 1.5),
                focal_scale: (0.85, 1.2),
                principal_offset: (-0.02, 0.02),
            },
        }
    }

    /// A second broad style with other ranges, for transfer evaluation (not for training).
    pub fn harsh() -> Self {
        let v = Self::varied();
        Self {
            traffic: TrafficStyle {
                close_lead_prob: 0.8,
                close_lead_gap_m: (3.0, 10.0),
                queue_prob: 0.7,
                beside_prob: 0.6,
                heavy_share: 0.5,
                extra_movers: (2, 6),
            },
            people: PeopleStyle { pedestrians_per_100m: (2.0, 10.0), cyclists_per_100m: (0.5, 2.5) },
            scenery: SceneryStyle { trees_per_100m: (2.0, 12.0), hedge_prob: 0.5, fence_prob: 0.5, overpass_prob: 0.3 },
            road: RoadStyle {
                no_markings_prob: 0.4,
                cobble_prob: 0.2,
                patches_per_100m: (2.0, 6.0),
                puddles_per_100m: (1.0, 4.0),
                asphalt_tone: (0.6, 1.4),
            },
            light: LightStyle {
                sun_elevation_deg: (5.0, 40.0),
                shadows: true,
                overcast_prob: 0.35,
                fog_prob: 0.2,
                fog_visibility_m: (100.0, 400.0),
                dusk_prob: 0.25,
            },
            sensor: SensorStyle {
                exposure_ev: (-1.0, 0.7),
                noise_sigma: (1.0, 6.0),
                blur_prob: 0.35,
                jpeg_prob: 0.5,
                jpeg_quality: (40, 85),
                ..v.sensor
            },
            camera: v.camera,
        }
    }

    /// Checks every range (lo ≤ hi, probabilities in [0, 1], physical bounds), naming the field.
    pub fn validate(&self) -> Result<(), String> {
        let span = |name: &str, s: Span, min: f64, max: f64| -> Result<(), String> {
            if !(s.0.is_finite() && s.1.is_finite()) || s.0 > s.1 || s.0 < min || s.1 > max {
                return Err(format!("{name} = [{}, {}] must be an ordered range within [{min}, {max}]", s.0, s.1));
            }
            Ok(())
        };
        let prob = |name: &str, p: f64| -> Result<(), String> {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{name} = {p} must be a probability in [0, 1]"));
            }
            Ok(())
        };
        let t = &self.traffic;
        prob("traffic.close_lead_prob", t.close_lead_prob)?;
        span("traffic.close_lead_gap_m", t.close_lead_gap_m, 2.0, 60.0)?;
        prob("traffic.queue_prob", t.queue_prob)?;
        prob("traffic.beside_prob", t.beside_prob)?;
        prob("traffic.heavy_share", t.heavy_share)?;
        if t.extra_movers.0 > t.extra_movers.1 || t.extra_movers.1 > 32 {
            return Err(format!(
                "traffic.extra_movers = [{}, {}] must be an ordered range within [0, 32]",
                t.extra_movers.0, t.extra_movers.1
            ));
        }
        span("people.pedestrians_per_100m", self.people.pedestrians_per_100m, 0.0, 50.0)?;
        span("people.cyclists_per_100m", self.people.cyclists_per_100m, 0.0, 20.0)?;
        let s = &self.scenery;
        span("scenery.trees_per_100m", s.trees_per_100m, 0.0, 50.0)?;
        prob("scenery.hedge_prob", s.hedge_prob)?;
        prob("scenery.fence_prob", s.fence_prob)?;
        prob("scenery.overpass_prob", s.overpass_prob)?;
        let r = &self.road;
        prob("road.no_markings_prob", r.no_markings_prob)?;
        prob("road.cobble_prob", r.cobble_prob)?;
        span("road.patches_per_100m", r.patches_per_100m, 0.0, 50.0)?;
        span("road.puddles_per_100m", r.puddles_per_100m, 0.0, 50.0)?;
        span("road.asphalt_tone", r.asphalt_tone, 0.2, 3.0)?;
        let l = &self.light;
        span("light.sun_elevation_deg", l.sun_elevation_deg, 1.0, 90.0)?;
        prob("light.overcast_prob", l.overcast_prob)?;
        prob("light.fog_prob", l.fog_prob)?;
        span("light.fog_visibility_m", l.fog_visibility_m, 10.0, 1e5)?;
        prob("light.dusk_prob", l.dusk_prob)?;
        let c = &self.sensor;
        span("sensor.exposure_ev", c.exposure_ev, -4.0, 4.0)?;
        span("sensor.exposure_jitter_ev", (0.0, c.exposure_jitter_ev), 0.0, 1.0)?;
        span("sensor.white_balance", (0.0, c.white_balance), 0.0, 0.5)?;
        span("sensor.noise_sigma", c.noise_sigma, 0.0, 64.0)?;
        prob("sensor.blur_prob", c.blur_prob)?;
        span("sensor.blur_px", c.blur_px, 0.0, 8.0)?;
        span("sensor.vignetting", c.vignetting, 0.0, 0.9)?;
        prob("sensor.jpeg_prob", c.jpeg_prob)?;
        if c.jpeg_quality.0 > c.jpeg_quality.1 || c.jpeg_quality.0 < 1 || c.jpeg_quality.1 > 100 {
            return Err(format!(
                "sensor.jpeg_quality = [{}, {}] must be an ordered range within [1, 100]",
                c.jpeg_quality.0, c.jpeg_quality.1
            ));
        }
        let m = &self.camera;
        span("camera.height_offset_m", m.height_offset_m, -2.0, 5.0)?;
        span("camera.pitch_offset_deg", m.pitch_offset_deg, -20.0, 20.0)?;
        span("camera.roll_offset_deg", m.roll_offset_deg, -20.0, 20.0)?;
        span("camera.focal_scale", m.focal_scale, 0.25, 4.0)?;
        span("camera.principal_offset", m.principal_offset, -0.25, 0.25)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip_through_toml_like_json() {
        for p in [StylePreset::Classic, StylePreset::Varied, StylePreset::Harsh] {
            let s = p.style();
            s.validate().unwrap();
            let j = serde_json::to_string(&s).unwrap();
            assert_eq!(serde_json::from_str::<WorldStyle>(&j).unwrap(), s);
        }
        assert_eq!(WorldStyle::default(), WorldStyle::varied());
    }

    #[test]
    fn a_partial_style_fills_in_the_varied_defaults_and_bad_ranges_are_named() {
        let s: WorldStyle = serde_json::from_str(r#"{"traffic": {"heavy_share": 0.9}}"#).unwrap();
        assert_eq!(s.traffic.heavy_share, 0.9);
        assert_eq!(s.traffic.close_lead_prob, WorldStyle::varied().traffic.close_lead_prob);
        assert_eq!(s.light, WorldStyle::varied().light);
        let mut bad = WorldStyle::varied();
        bad.road.asphalt_tone = (1.2, 0.8);
        assert!(bad.validate().unwrap_err().contains("road.asphalt_tone"));
        let mut bad = WorldStyle::varied();
        bad.light.fog_prob = 1.5;
        assert!(bad.validate().unwrap_err().contains("light.fog_prob"));
        assert!(serde_json::from_str::<WorldStyle>(r#"{"traffic": {"heavy": 0.9}}"#).is_err());
    }
}
