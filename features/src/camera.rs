//! Camera names and the `steps` columns holding their frames.

use crate::error::FeatureError;
pub use raid_schemas::columns::CAMERAS;

/// The `steps` column of `camera`.
pub fn frame_column(camera: &str) -> Result<&'static str, FeatureError> {
    raid_schemas::columns::camera_column(camera)
        .ok_or_else(|| FeatureError::UnknownCamera(camera.to_string()))
}
