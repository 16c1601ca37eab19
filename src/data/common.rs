//! The vocabulary every data source shares - synthetic scenes, Argoverse 2, the lane graph and
//! the backbones: the time step, the turn a lane makes, the angle helper and the horizon presets
//! (`SynthConfig`: history and future lengths of each benchmark). It depends on no data source,
//! so every source imports it and none imports another for these.

use std::fmt;
use std::str::FromStr;

/// Time step (s): every source and the backbones run at 10 Hz.
pub const DT: f64 = 0.1;

/// Which way a lane turns (`lane_turn_direction` values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    /// Straight ahead, or no turn (0).
    None = 0,
    /// A left turn (1).
    Left = 1,
    /// A right turn (2).
    Right = 2,
}

/// `a` wrapped into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut x = a % two_pi;
    if x <= -std::f64::consts::PI {
        x += two_pi;
    } else if x > std::f64::consts::PI {
        x -= two_pi;
    }
    x
}

/// A horizon preset: history and future lengths at 10 Hz, and the segment count N of the model
/// the shipped weights of that preset use (the whole model, `model_config`, is defined in
/// `data::backbone`, beside the D and K it takes from the backbone).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SynthConfig {
    /// The preset's name (`argo1`, `av2`), as parsed and displayed.
    pub name: &'static str,
    /// H, history steps including the present.
    pub history_steps: usize,
    /// T, future steps.
    pub future_steps: usize,
    /// N, refinement segments.
    pub segments: usize,
    /// Whether the maps mark traffic controls (`lane_traffic_control`). Argoverse 2 maps carry
    /// none, so the av2 world marks none either: its drivers still stop at stop lines, and the
    /// lane graph marks every intersection entry as a possible stop, as on real AV2 maps.
    pub traffic_controls: bool,
}

impl SynthConfig {
    /// Argoverse 1: 2 s of history, 3 s of future.
    pub const ARGO1: Self = Self {
        name: "argo1",
        history_steps: 20,
        future_steps: 30,
        segments: 2,
        traffic_controls: true,
    };
    /// Argoverse 2: 5 s of history, 6 s of future.
    pub const AV2: Self = Self {
        name: "av2",
        history_steps: 50,
        future_steps: 60,
        segments: 4,
        traffic_controls: false,
    };
}

impl FromStr for SynthConfig {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "argo1" => Ok(Self::ARGO1),
            "av2" => Ok(Self::AV2),
            _ => Err(format!("unknown config `{s}` (expected argo1 or av2)")),
        }
    }
}

impl fmt::Display for SynthConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name)
    }
}
