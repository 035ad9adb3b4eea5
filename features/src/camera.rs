//! Camera names and the `steps` columns holding their frames.

use crate::error::FeatureError;
use raid_schemas::columns::steps as s;

/// Cameras a LIBERO step records.
pub const CAMERAS: &[(&str, &str)] = &[
    ("agentview", s::AGENTVIEW_RGB),
    ("eye_in_hand", s::EYE_IN_HAND_RGB),
];

/// The `steps` column of `camera`.
pub fn frame_column(camera: &str) -> Result<&'static str, FeatureError> {
    CAMERAS
        .iter()
        .find(|(c, _)| *c == camera)
        .map(|(_, col)| *col)
        .ok_or_else(|| {
            FeatureError::Invalid(format!(
                "unknown camera `{camera}` (expected {})",
                CAMERAS
                    .iter()
                    .map(|(c, _)| *c)
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}
