//! Which MCAP topics feed which step fields: from flags or a TOML file a lab writes
//! once for its robot.

use crate::resample::Matching;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a topic mapping cannot be read or used.
#[derive(Debug, Error)]
pub enum MappingError {
    /// The mapping file could not be read.
    #[error("{}: {error}", path.display())]
    Read {
        /// The mapping file.
        path: PathBuf,
        /// What the file system said.
        error: std::io::Error,
    },
    /// The mapping file is not valid TOML or has an unknown key.
    #[error("{}: {error}", path.display())]
    Parse {
        /// The mapping file.
        path: PathBuf,
        /// What the TOML parser said.
        error: toml::de::Error,
    },
    /// No image topic was given.
    #[error("an image topic is required (--image-topic or image_topic in the mapping)")]
    NoImageTopic,
    /// No action topic was given.
    #[error("an action topic is required (--action-topic or action_topic in the mapping)")]
    NoActionTopic,
    /// A rate, tolerance or gap that is zero, negative or not finite.
    #[error("{setting} must be a positive number")]
    NotPositive {
        /// The setting, as named in a mapping file.
        setting: &'static str,
    },
}

/// Topic layout and resampling settings of an MCAP log.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TopicMapping {
    /// Third-person camera (Image or CompressedImage); its stamps are the default clock.
    pub image_topic: Option<String>,
    /// Wrist camera.
    pub wrist_image_topic: Option<String>,
    /// 7-D action (MultiArray, JointState) or 6-D Twist(Stamped) plus `gripper_topic`.
    pub action_topic: Option<String>,
    /// Joint positions (JointState or MultiArray).
    pub joint_topic: Option<String>,
    /// Gripper command or state (Float32/64, MultiArray, JointState; first value).
    pub gripper_topic: Option<String>,
    /// Fixed step rate in Hz instead of the image clock.
    pub rate: Option<f64>,
    /// How each step picks a topic's sample: nearest in time (default) or latest at
    /// or before the step time. `match` in a mapping file, `--match` on the command line.
    #[serde(rename = "match")]
    pub matching: Option<Matching>,
    /// How far a sample may be from the step time, in seconds (default: half a period
    /// with nearest matching, one period with latest).
    pub tolerance: Option<f64>,
    /// Split into episodes where the action stream pauses longer than this (seconds).
    pub split_on_gap: Option<f64>,
    /// Dataset name (default `mcap`).
    pub dataset: Option<String>,
    /// Task name (default: the file stem).
    pub task_name: Option<String>,
    /// Language instruction.
    pub language: Option<String>,
}

impl TopicMapping {
    /// Reads a mapping from a TOML file (same keys as the flags, snake_case).
    pub fn from_toml_file(path: &Path) -> Result<TopicMapping, MappingError> {
        let text = std::fs::read_to_string(path).map_err(|error| MappingError::Read {
            path: path.to_path_buf(),
            error,
        })?;
        toml::from_str(&text).map_err(|error| MappingError::Parse {
            path: path.to_path_buf(),
            error,
        })
    }

    /// `self` with every setting that `over` gives replaced by it.
    pub fn overlay(self, over: TopicMapping) -> TopicMapping {
        TopicMapping {
            image_topic: over.image_topic.or(self.image_topic),
            wrist_image_topic: over.wrist_image_topic.or(self.wrist_image_topic),
            action_topic: over.action_topic.or(self.action_topic),
            joint_topic: over.joint_topic.or(self.joint_topic),
            gripper_topic: over.gripper_topic.or(self.gripper_topic),
            rate: over.rate.or(self.rate),
            matching: over.matching.or(self.matching),
            tolerance: over.tolerance.or(self.tolerance),
            split_on_gap: over.split_on_gap.or(self.split_on_gap),
            dataset: over.dataset.or(self.dataset),
            task_name: over.task_name.or(self.task_name),
            language: over.language.or(self.language),
        }
    }

    /// Checks the required topics are given and the numbers make sense.
    pub fn validate(&self) -> Result<(), MappingError> {
        if self.image_topic.is_none() {
            return Err(MappingError::NoImageTopic);
        }
        if self.action_topic.is_none() {
            return Err(MappingError::NoActionTopic);
        }
        for (setting, v) in [
            ("rate", self.rate),
            ("tolerance", self.tolerance),
            ("split_on_gap", self.split_on_gap),
        ] {
            if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
                return Err(MappingError::NotPositive { setting });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_the_file() {
        let file: TopicMapping =
            toml::from_str("image_topic = \"/cam\"\naction_topic = \"/act\"\nrate = 10.0\n")
                .unwrap();
        let flags = TopicMapping {
            action_topic: Some("/cmd".into()),
            ..Default::default()
        };
        let m = file.overlay(flags);
        assert_eq!(m.image_topic.as_deref(), Some("/cam"));
        assert_eq!(m.action_topic.as_deref(), Some("/cmd"));
        assert_eq!(m.rate, Some(10.0));
        m.validate().unwrap();
    }

    #[test]
    fn match_key_is_read_and_overridden() {
        let file: TopicMapping = toml::from_str("match = \"latest\"\n").unwrap();
        assert_eq!(file.matching, Some(Matching::Latest));
        let flags = TopicMapping {
            matching: Some(Matching::Nearest),
            ..Default::default()
        };
        assert_eq!(
            file.clone().overlay(flags).matching,
            Some(Matching::Nearest)
        );
        assert_eq!(
            file.overlay(TopicMapping::default()).matching,
            Some(Matching::Latest)
        );
        assert!(toml::from_str::<TopicMapping>("match = \"closest\"").is_err());
    }

    #[test]
    fn unknown_keys_and_missing_topics_are_refused() {
        assert!(toml::from_str::<TopicMapping>("image_topik = \"/x\"").is_err());
        assert!(TopicMapping::default()
            .validate()
            .unwrap_err()
            .to_string()
            .contains("image topic"));
    }
}
