//! raidstore's features stage: encoders (ONNX Runtime through `ort`, and a
//! weight-free built-in one) and the featurisation job that fills the `features`
//! table. (Normalisation statistics live in `raid-stats`.)
#![warn(missing_docs)]

pub mod area;
pub mod builtin;
pub mod camera;
pub mod encoder;
pub mod error;
pub mod frame;
pub mod job;
pub mod models;
pub mod onnx;
pub mod preprocess;
pub mod registry;
pub mod resample;
pub mod runtime;
pub mod spec;

pub use builtin::BuiltinEncoder;
pub use encoder::{Encoder, EncoderInfo, InputBatch, Preprocess};
pub use error::{FeatureError, RuntimeError, SpecError};
pub use frame::{Frame, Orientation};
pub use job::{featurise, FeatureOptions, FeatureReport};
pub use onnx::OnnxEncoder;
pub use runtime::Device;
pub use spec::EncoderSpec;
