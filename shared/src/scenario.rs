//! The scenario file of SPEC §7 (TOML), shared by the in-process simulation and the plant daemon.
//!
//! Parsing is strict: unknown keys, non-finite numbers, targets outside the workspace, damping
//! outside [450, 850] and an empty move list are refused with a message that names the field.

use std::path::Path;

use glam::DVec3;
use serde::Deserialize;

use crate::arm::workspace;
use crate::teacher::{DAMPING_MAX, DAMPING_MIN};

fn default_rate() -> f64 {
    1000.0
}
fn default_timeout() -> f64 {
    6.0
}

/// One move: reach `target` with damping C, carrying `payload_kg` from its start on.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Move {
    pub target: [f64; 3],
    pub damping: f64,
    #[serde(default)]
    pub payload_kg: f64,
    /// > 0: a waypoint; the move ends once the tip is this close to the target.
    #[serde(default)]
    pub switch_within_m: f64,
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
}

/// A scenario: start at rest at `start`, then the moves in order.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    pub start: [f64; 3],
    #[serde(default)]
    pub adapt: bool,
    #[serde(rename = "move", default)]
    pub moves: Vec<Move>,
}

/// A scenario that could not be read, with the field at fault.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("malformed scenario: {0}")]
    Syntax(String),
    #[error("scenario field `{field}`: {problem}")]
    Field { field: String, problem: String },
}

fn field(field: impl Into<String>, problem: impl Into<String>) -> ScenarioError {
    ScenarioError::Field {
        field: field.into(),
        problem: problem.into(),
    }
}

fn check_point(name: &str, p: [f64; 3]) -> Result<(), ScenarioError> {
    if let Some(i) = p.iter().position(|x| !x.is_finite()) {
        return Err(field(
            format!("{name}[{i}]"),
            "is not a finite number (NaN or Inf)",
        ));
    }
    workspace::check(DVec3::from_array(p)).map_err(|why| {
        field(
            name,
            format!(
                "[{}, {}, {}] {}; targets and starts must lie in the workspace \
                 (x > 0.05 m, 0.2 m <= |r| <= 0.75 m, >= 0.1 m from the z axis)",
                p[0],
                p[1],
                p[2],
                why.describe()
            ),
        )
    })
}

impl Scenario {
    /// Parses and validates TOML text.
    pub fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| {
            // toml's message names the key (unknown field `x`, expected ...) and the line.
            ScenarioError::Syntax(e.to_string().trim_end().to_string())
        })?;
        s.validate()?;
        Ok(s)
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Scenario::parse(&text)
    }

    /// The checks of SPEC §7 beyond syntax.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !self.rate_hz.is_finite() || !(10.0..=100_000.0).contains(&self.rate_hz) {
            return Err(field(
                "rate_hz",
                format!("{} is outside [10, 100000] Hz", self.rate_hz),
            ));
        }
        check_point("start", self.start)?;
        if self.moves.is_empty() {
            return Err(field(
                "move",
                "the move list is empty: add at least one [[move]]",
            ));
        }
        for (i, m) in self.moves.iter().enumerate() {
            let f = |name: &str| format!("move[{i}].{name}");
            check_point(&f("target"), m.target)?;
            if !m.damping.is_finite() || !(DAMPING_MIN..=DAMPING_MAX).contains(&m.damping) {
                return Err(field(
                    f("damping"),
                    format!("{} is outside [450, 850] Ns/m", m.damping),
                ));
            }
            if !m.payload_kg.is_finite() || !(0.0..=10.0).contains(&m.payload_kg) {
                return Err(field(
                    f("payload_kg"),
                    format!("{} is outside [0, 10] kg", m.payload_kg),
                ));
            }
            if !m.switch_within_m.is_finite() || !(0.0..=1.0).contains(&m.switch_within_m) {
                return Err(field(
                    f("switch_within_m"),
                    format!("{} is outside [0, 1] m", m.switch_within_m),
                ));
            }
            if !(m.timeout_s.is_finite() && m.timeout_s > 0.0 && m.timeout_s <= 3600.0) {
                return Err(field(
                    f("timeout_s"),
                    format!("{} is outside (0, 3600] s", m.timeout_s),
                ));
            }
        }
        Ok(())
    }

    /// The time step, s.
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Writes the scenario back as TOML in the SPEC §7 layout.
    pub fn to_toml(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let p = |v: [f64; 3]| format!("[{:?}, {:?}, {:?}]", v[0], v[1], v[2]);
        let _ = writeln!(s, "rate_hz = {:?}", self.rate_hz);
        let _ = writeln!(s, "start = {}", p(self.start));
        let _ = writeln!(s, "adapt = {}", self.adapt);
        for m in &self.moves {
            let _ = writeln!(s, "\n[[move]]");
            let _ = writeln!(s, "target = {}", p(m.target));
            let _ = writeln!(s, "damping = {:?}", m.damping);
            let _ = writeln!(s, "payload_kg = {:?}", m.payload_kg);
            let _ = writeln!(s, "switch_within_m = {:?}", m.switch_within_m);
            let _ = writeln!(s, "timeout_s = {:?}", m.timeout_s);
        }
        s
    }
}
