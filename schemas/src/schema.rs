//! Arrow schemas of the store's tables.

use crate::columns::{
    bank_payload as b, banks as bk, episode_stats as st, episodes as e, features as f,
    sources as src, steps as s,
};
use deltalake::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use std::sync::Arc;

/// Width of a LIBERO action: dpos(3), daxis-angle(3), gripper.
pub const ACTION_DIM: i32 = 7;

fn list_f64() -> DataType {
    DataType::List(Arc::new(Field::new("item", DataType::Float64, true)))
}

/// Arrow type of the `action` column: FixedSizeList<f32, 7>.
pub fn action_type() -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, true)),
        ACTION_DIM,
    )
}

/// Schema of the `episodes` table.
pub fn episodes_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(e::EPISODE_ID, DataType::Utf8, false),
        Field::new(e::DATASET, DataType::Utf8, false),
        Field::new(e::TASK_INDEX, DataType::Int32, true),
        Field::new(e::TASK_NAME, DataType::Utf8, false),
        Field::new(e::LANGUAGE, DataType::Utf8, false),
        Field::new(e::SOURCE_URI, DataType::Utf8, false),
        Field::new(e::SOURCE_SHA256, DataType::Utf8, false),
        Field::new(e::SOURCE_FORMAT, DataType::Utf8, false),
        Field::new(e::DEMO_KEY, DataType::Utf8, false),
        Field::new(e::N_STEPS, DataType::Int64, false),
        Field::new(e::FPS, DataType::Float64, false),
        Field::new(e::IMAGE_CONVENTION, DataType::Utf8, false),
        Field::new(e::ATTRS, DataType::Utf8, false),
    ]))
}

/// Schema of the `sources` table.
pub fn sources_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(src::SOURCE_SHA256, DataType::Utf8, false),
        Field::new(src::SOURCE_URI, DataType::Utf8, false),
        Field::new(src::SOURCE_FORMAT, DataType::Utf8, false),
        Field::new(src::BYTES, DataType::Int64, false),
        Field::new(src::N_EPISODES, DataType::Int64, false),
        Field::new(src::ATTRS, DataType::Utf8, false),
    ]))
}

/// Schema of the `steps` table.
pub fn steps_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(s::EPISODE_ID, DataType::Utf8, false),
        Field::new(s::STEP, DataType::Int64, false),
        Field::new(s::ACTION, action_type(), false),
        Field::new(s::JOINT_STATES, list_f64(), true),
        Field::new(s::GRIPPER_STATES, list_f64(), true),
        Field::new(s::EE_POS, list_f64(), true),
        Field::new(s::EE_ORI, list_f64(), true),
        Field::new(s::EE_STATES, list_f64(), true),
        Field::new(s::ROBOT_STATES, list_f64(), true),
        Field::new(s::STATES, list_f64(), true),
        Field::new(s::REWARD, DataType::Float32, false),
        Field::new(s::DONE, DataType::Boolean, false),
        Field::new(s::IS_FIRST, DataType::Boolean, false),
        Field::new(s::IS_LAST, DataType::Boolean, false),
        Field::new(s::AGENTVIEW_RGB, DataType::Binary, false),
        Field::new(s::EYE_IN_HAND_RGB, DataType::Binary, true),
        Field::new(s::IMAGE_HEIGHT, DataType::Int32, false),
        Field::new(s::IMAGE_WIDTH, DataType::Int32, false),
    ]))
}

/// Arrow type of a `D`-dim feature vector: FixedSizeList<f32, D>.
pub fn feature_type(dim: i32) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), dim)
}

/// Schema of the `features` table for vectors of `dim` values. Delta stores the
/// vector as a list, so encoders of different widths share one table.
pub fn features_schema(dim: i32) -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(f::EPISODE_ID, DataType::Utf8, false),
        Field::new(f::STEP, DataType::Int64, false),
        Field::new(f::ENCODER_ID, DataType::Utf8, false),
        Field::new(f::CAMERA, DataType::Utf8, false),
        Field::new(f::FEAT, feature_type(dim), false),
    ]))
}

/// Schema of the `features` table as read back (vectors as lists).
pub fn features_read_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(f::EPISODE_ID, DataType::Utf8, false),
        Field::new(f::STEP, DataType::Int64, false),
        Field::new(f::ENCODER_ID, DataType::Utf8, false),
        Field::new(f::CAMERA, DataType::Utf8, false),
        Field::new(
            f::FEAT,
            DataType::List(Arc::new(Field::new("item", DataType::Float32, true))),
            false,
        ),
    ]))
}

/// Schema of the `episode_stats` table.
pub fn episode_stats_schema() -> SchemaRef {
    let list = |t: DataType| DataType::List(Arc::new(Field::new("item", t, true)));
    Arc::new(Schema::new(vec![
        Field::new(st::EPISODE_ID, DataType::Utf8, false),
        Field::new(st::FIELD, DataType::Utf8, false),
        Field::new(st::DIM, DataType::Int32, false),
        Field::new(st::COUNT, DataType::Int64, false),
        Field::new(st::MEAN, DataType::Float64, false),
        Field::new(st::M2, DataType::Float64, false),
        Field::new(st::MIN, DataType::Float64, false),
        Field::new(st::MAX, DataType::Float64, false),
        Field::new(st::HIST_SCHEME, DataType::Utf8, false),
        Field::new(st::HIST_BINS, list(DataType::Int32), false),
        Field::new(st::HIST_COUNTS, list(DataType::Int64), false),
    ]))
}

/// Schema of a bank payload with features of `dim` values (keys of `2 * dim`).
pub fn bank_payload_schema(dim: i32) -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(b::EPISODE_ID, DataType::Utf8, false),
        Field::new(b::STEP, DataType::Int64, false),
        Field::new(b::NEXT_STEP, DataType::Int64, false),
        Field::new(b::TASK, DataType::Int64, false),
        Field::new(b::SPLIT, DataType::Utf8, false),
        Field::new(b::SERVED, DataType::Boolean, false),
        Field::new(b::FEAT_T, feature_type(dim), false),
        Field::new(b::FEAT_NEXT, feature_type(dim), false),
        Field::new(b::KEY, feature_type(2 * dim), false),
        Field::new(b::ACTION, action_type(), false),
        Field::new(b::ACTION_NORM, action_type(), false),
    ]))
}

/// Schema of a bank payload segment (`banks/<name>/segments/<sha256>.arrow`): the
/// raw transitions, sorted by episode and step; split, key and normalised action
/// are derived when a snapshot loads.
pub fn bank_segment_schema(dim: i32) -> SchemaRef {
    Arc::new(Schema::new(vec![
        Field::new(b::EPISODE_ID, DataType::Utf8, false),
        Field::new(b::STEP, DataType::Int64, false),
        Field::new(b::NEXT_STEP, DataType::Int64, false),
        Field::new(b::TASK, DataType::Int64, false),
        Field::new(b::FEAT_T, feature_type(dim), false),
        Field::new(b::FEAT_NEXT, feature_type(dim), false),
        Field::new(b::ACTION, action_type(), false),
    ]))
}

/// Schema of the `banks` table.
pub fn banks_schema() -> SchemaRef {
    let tags = DataType::List(Arc::new(Field::new("item", DataType::Utf8, true)));
    Arc::new(Schema::new(vec![
        Field::new(bk::NAME, DataType::Utf8, false),
        Field::new(bk::BANK_ID, DataType::Utf8, false),
        Field::new(bk::CREATED_AT, DataType::Utf8, false),
        Field::new(bk::TAGS, tags, false),
        Field::new(bk::PROTOCOL, DataType::Utf8, false),
        Field::new(bk::DATASET, DataType::Utf8, false),
        Field::new(bk::ENCODER_ID, DataType::Utf8, false),
        Field::new(bk::ALIGNMENT, DataType::Utf8, false),
        Field::new(bk::TRAIN_EPISODES, DataType::Int64, false),
        Field::new(bk::VAL_EPISODES, DataType::Int64, false),
        Field::new(bk::TRAIN_TRANSITIONS, DataType::Int64, false),
        Field::new(bk::VAL_TRANSITIONS, DataType::Int64, false),
        Field::new(bk::SERVED, DataType::Int64, false),
        Field::new(bk::PAYLOAD_BYTES, DataType::Int64, false),
    ]))
}

/// Schema of the `runs` table (built from the run manifests).
pub fn runs_schema() -> SchemaRef {
    use crate::columns::runs as r;
    let dims = DataType::List(Arc::new(Field::new("item", DataType::Float64, true)));
    Arc::new(Schema::new(vec![
        Field::new(r::RUN_ID, DataType::Utf8, false),
        Field::new(r::CREATED_AT, DataType::Utf8, false),
        Field::new(r::KIND, DataType::Utf8, false),
        Field::new(r::MODEL, DataType::Utf8, false),
        Field::new(r::BANK_NAME, DataType::Utf8, false),
        Field::new(r::BANK_ID, DataType::Utf8, false),
        Field::new(r::PROTOCOL, DataType::Utf8, false),
        Field::new(r::ENCODER_ID, DataType::Utf8, false),
        Field::new(r::SEED, DataType::Int64, false),
        Field::new(r::EPOCHS, DataType::Int64, false),
        Field::new(r::BEST_EPOCH, DataType::Int64, false),
        Field::new(r::BEST_VAL_MSE, DataType::Float64, false),
        Field::new(r::VAL_MSE_PER_DIM, dims, false),
        Field::new(r::FINAL_TRAIN_MSE, DataType::Float64, false),
        Field::new(r::DEVICE, DataType::Utf8, false),
        Field::new(r::WALL_SECONDS, DataType::Float64, false),
    ]))
}

/// The `rebuilds` catalog table: one row per finished rebuild, from its report.
pub fn rebuilds_schema() -> SchemaRef {
    use crate::columns::rebuilds as r;
    Arc::new(Schema::new(vec![
        Field::new(r::REBUILD_ID, DataType::Utf8, false),
        Field::new(r::STARTED_AT, DataType::Utf8, false),
        Field::new(r::SECONDS, DataType::Float64, false),
        Field::new(r::OWNER, DataType::Utf8, false),
        Field::new(r::FILES_SEEN, DataType::Int64, false),
        Field::new(r::FILES_INGESTED, DataType::Int64, false),
        Field::new(r::FILES_FAILED, DataType::Int64, false),
        Field::new(r::EPISODES_ADDED, DataType::Int64, false),
        Field::new(r::STEPS_ADDED, DataType::Int64, false),
        Field::new(r::FEATURES_ADDED, DataType::Int64, false),
        Field::new(r::BANKS_PUBLISHED, DataType::Int64, false),
        Field::new(r::REPORT, DataType::Utf8, false),
    ]))
}

/// The `evals` catalog table: one row per evaluated episode, from the eval manifests.
pub fn evals_schema() -> SchemaRef {
    use crate::columns::evals as e;
    Arc::new(Schema::new(vec![
        Field::new(e::EVAL_ID, DataType::Utf8, false),
        Field::new(e::CREATED_AT, DataType::Utf8, false),
        Field::new(e::RUN_ID, DataType::Utf8, false),
        Field::new(e::MODEL, DataType::Utf8, false),
        Field::new(e::BANK_ID, DataType::Utf8, false),
        Field::new(e::WORLD_MODEL, DataType::Utf8, false),
        Field::new(e::SUITE, DataType::Utf8, false),
        Field::new(e::TASK, DataType::Int64, false),
        Field::new(e::INIT_STATE, DataType::Int64, false),
        Field::new(e::SEED, DataType::Int64, false),
        Field::new(e::SUCCESS, DataType::Boolean, false),
        Field::new(e::STEPS, DataType::Int64, false),
        Field::new(e::RETURN, DataType::Float64, false),
        Field::new(e::FAILURE, DataType::Utf8, true),
    ]))
}
