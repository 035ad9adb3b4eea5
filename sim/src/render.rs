//! How the simulator draws its frames. `faithful` is LIBERO's defaults (the frames
//! of the official datasets); `fast` draws cheaper frames of the very same
//! physics (see `sim/python/raidsim_render.py` for what it changes). The mode is
//! part of the data: every recorded episode and every eval and GRPO manifest
//! names it, and `auto` deploys a policy in the mode its bank's frames were drawn in.

use raid_schemas::eval::RenderRecord;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fmt;
use std::str::FromStr;

/// The demo attribute that records an episode's render mode.
pub const RENDER_MODE_ATTR: &str = "render_mode";

/// How frames are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RenderMode {
    /// No MSAA, a frame-sized buffer, no reflections or skybox, no unread frames.
    Fast,
    /// LIBERO's defaults.
    Faithful,
}

impl RenderMode {
    /// The name the worker and the attrs use.
    pub fn as_str(self) -> &'static str {
        match self {
            RenderMode::Fast => "fast",
            RenderMode::Faithful => "faithful",
        }
    }

    /// The mode an episode's attrs record; episodes without one (ingested LIBERO
    /// files, and sim episodes recorded before modes existed) are `faithful`.
    pub fn of_attrs(demo_attrs: &serde_json::Value) -> RenderMode {
        match demo_attrs.get(RENDER_MODE_ATTR).and_then(|v| v.as_str()) {
            Some("fast") => RenderMode::Fast,
            _ => RenderMode::Faithful,
        }
    }
}

impl fmt::Display for RenderMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the user asked for: a mode, or `auto`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RenderChoice {
    /// The mode of the bank's frames (`faithful` when it mixes modes).
    #[default]
    Auto,
    /// Always `fast`.
    Fast,
    /// Always `faithful`.
    Faithful,
}

/// A `--render` that is none of `fast`, `faithful`, `auto`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown render mode `{0}` (expected fast, faithful or auto)")]
pub struct UnknownRenderChoice(
    /// The value given.
    pub String,
);

impl FromStr for RenderChoice {
    type Err = UnknownRenderChoice;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(RenderChoice::Auto),
            "fast" => Ok(RenderChoice::Fast),
            "faithful" => Ok(RenderChoice::Faithful),
            other => Err(UnknownRenderChoice(other.to_string())),
        }
    }
}

impl fmt::Display for RenderChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            RenderChoice::Auto => "auto",
            RenderChoice::Fast => "fast",
            RenderChoice::Faithful => "faithful",
        })
    }
}

/// The mode a job deploys in, and what it says of the bank's frames.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RenderDecision {
    /// The mode the simulator runs in.
    pub mode: RenderMode,
    /// What was asked for.
    pub requested: RenderChoice,
    /// The modes of the bank's episodes' frames.
    pub bank_modes: BTreeSet<RenderMode>,
    /// Why the bank's frames and the deployed frames differ, when they do.
    pub warning: Option<String>,
}

impl RenderDecision {
    /// The manifest's account of the decision.
    pub fn record(&self) -> RenderRecord {
        RenderRecord {
            mode: self.mode.to_string(),
            requested: self.requested.to_string(),
            bank_modes: self.bank_modes.iter().map(|m| m.to_string()).collect(),
            warning: self.warning.clone(),
        }
    }
}

/// Decides the mode of a job whose policy retrieves from a bank whose episodes
/// were drawn in `bank_modes`: `auto` follows the bank (`faithful` when it mixes
/// modes), and a mix or a contradiction is said, not hidden.
pub fn decide(requested: RenderChoice, bank_modes: &BTreeSet<RenderMode>) -> RenderDecision {
    let only = match bank_modes.len() {
        1 => bank_modes.iter().next().copied(),
        _ => None,
    };
    let mode = match requested {
        RenderChoice::Fast => RenderMode::Fast,
        RenderChoice::Faithful => RenderMode::Faithful,
        RenderChoice::Auto => only.unwrap_or(RenderMode::Faithful),
    };
    let names = |m: &BTreeSet<RenderMode>| {
        m.iter()
            .map(|m| m.as_str())
            .collect::<Vec<_>>()
            .join(" and ")
    };
    let warning = if bank_modes.len() > 1 {
        Some(format!(
            "the bank mixes {} frames; deploying in {mode} mode",
            names(bank_modes)
        ))
    } else {
        match only {
            Some(bank) if bank != mode => Some(format!(
                "--render {mode} contradicts the bank, whose frames are {bank}"
            )),
            _ => None,
        }
    };
    RenderDecision {
        mode,
        requested,
        bank_modes: bank_modes.clone(),
        warning,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn modes(m: &[RenderMode]) -> BTreeSet<RenderMode> {
        m.iter().copied().collect()
    }

    #[test]
    fn auto_follows_the_bank_and_says_nothing() {
        let d = decide(RenderChoice::Auto, &modes(&[RenderMode::Fast]));
        assert_eq!((d.mode, d.warning), (RenderMode::Fast, None));
        let d = decide(RenderChoice::Auto, &modes(&[RenderMode::Faithful]));
        assert_eq!((d.mode, d.warning), (RenderMode::Faithful, None));
    }

    #[test]
    fn a_mixed_bank_deploys_faithful_and_says_so() {
        let d = decide(
            RenderChoice::Auto,
            &modes(&[RenderMode::Fast, RenderMode::Faithful]),
        );
        assert_eq!(d.mode, RenderMode::Faithful);
        assert!(d.warning.unwrap().contains("mixes fast and faithful"));
    }

    #[test]
    fn a_contradicting_flag_wins_and_is_said() {
        let d = decide(RenderChoice::Fast, &modes(&[RenderMode::Faithful]));
        assert_eq!(d.mode, RenderMode::Fast);
        assert!(d.warning.unwrap().contains("contradicts"));
        assert_eq!(
            decide(RenderChoice::Fast, &modes(&[RenderMode::Fast])).warning,
            None
        );
    }

    #[test]
    fn episodes_without_a_mode_are_faithful_and_choices_parse() {
        assert_eq!(RenderMode::of_attrs(&json!({})), RenderMode::Faithful);
        assert_eq!(
            RenderMode::of_attrs(&json!({"render_mode": "fast"})),
            RenderMode::Fast
        );
        assert_eq!("auto".parse(), Ok(RenderChoice::Auto));
        assert!("quick"
            .parse::<RenderChoice>()
            .unwrap_err()
            .to_string()
            .contains("quick"));
    }
}
