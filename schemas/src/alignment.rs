//! Which recorded action belongs to a transition obs[t] -> obs[t+1].

use crate::error::SchemaError;
use std::{fmt, str::FromStr};

/// The action paired with the transition obs[t] -> obs[t+1].
///
/// LIBERO records obs[t] *after* applying actions[t], so the action that causes
/// obs[t] -> obs[t+1] is actions[t+1] (`Next`, the default). `Same` pairs it with
/// actions[t], the RAID reference's convention, kept for comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// actions[t+1]: correct for LIBERO recordings.
    #[default]
    Next,
    /// actions[t]: the reference's convention.
    Same,
}

impl Alignment {
    /// The name used on the command line, in SQL and in manifests.
    pub fn as_str(self) -> &'static str {
        match self {
            Alignment::Next => "next",
            Alignment::Same => "same",
        }
    }

    /// Offset from step t of the step whose recorded action is used.
    pub fn action_offset(self) -> i64 {
        match self {
            Alignment::Next => 1,
            Alignment::Same => 0,
        }
    }
}

impl fmt::Display for Alignment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Alignment {
    type Err = SchemaError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "next" => Ok(Alignment::Next),
            "same" => Ok(Alignment::Same),
            other => Err(SchemaError::Unknown {
                what: "alignment",
                found: other.to_string(),
                expected: "next, same".into(),
            }),
        }
    }
}
