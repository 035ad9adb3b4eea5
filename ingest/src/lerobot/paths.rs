//! Where an episode's files are: `info.json`'s `data_path` and `video_path`
//! templates (Python format strings such as `chunk-{chunk_index:03d}`) filled for
//! v3.0's shared files or v2.1's one file per episode.

use super::info::{Info, Version};
use super::meta::Episode;
use crate::error::IngestError;
use crate::source_path::inside;
use std::path::{Path, PathBuf};

/// `template` with each `{name}` or `{name:0Nd}` replaced by its value in `values`;
/// a name it does not know is an error naming it.
pub fn fill(template: &str, values: &[(&str, Value<'_>)]) -> Result<String, TemplateError> {
    let mut out = String::with_capacity(template.len() + 8);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..].find('}').ok_or(TemplateError::Unclosed)? + open;
        let field = &rest[open + 1..close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
            .ok_or_else(|| TemplateError::UnknownName(name.to_string()))?;
        out.push_str(&value.formatted(spec)?);
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Why a path template cannot be filled.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    /// A `{` without its `}`.
    #[error("has an unclosed `{{`")]
    Unclosed,
    /// A placeholder this layout version does not define.
    #[error("names `{0}`, which this layout version does not fill")]
    UnknownName(String),
    /// A format spec other than empty, `d` or `0Nd`.
    #[error("has the format spec `{0}`, which is not read (only `d` and `0Nd` are)")]
    Spec(String),
    /// A `0Nd` spec wider than a file name can be.
    #[error("pads to {0} digits, more than the {MAX_WIDTH} of a file name")]
    Width(usize),
}

/// The widest `0Nd` spec filled: a file name's longest (`NAME_MAX`).
const MAX_WIDTH: usize = 255;

/// A value a template may hold.
#[derive(Debug, Clone, Copy)]
pub enum Value<'a> {
    /// An index, formatted by `{:0Nd}` specs.
    Int(i64),
    /// A text such as a video key.
    Text(&'a str),
}

impl Value<'_> {
    /// The value as the format spec `spec` (empty, `d`, or `0Nd`) writes it.
    fn formatted(&self, spec: &str) -> Result<String, TemplateError> {
        match (self, spec) {
            (Value::Text(t), "") => Ok(t.to_string()),
            (Value::Int(i), "" | "d") => Ok(i.to_string()),
            (Value::Int(i), s) if s.starts_with('0') && s.ends_with('d') => {
                let width: usize = s[1..s.len() - 1]
                    .parse()
                    .map_err(|_| TemplateError::Spec(s.to_string()))?;
                if width > MAX_WIDTH {
                    return Err(TemplateError::Width(width));
                }
                Ok(format!("{i:0width$}"))
            }
            (_, s) => Err(TemplateError::Spec(s.to_string())),
        }
    }
}

/// The data file that holds `episode`'s rows.
pub fn data_file(dir: &Path, info: &Info, episode: &Episode) -> Result<PathBuf, IngestError> {
    let values = match (info.version, episode.data) {
        (Version::V3_0, Some(((chunk, file), _))) => {
            vec![
                ("chunk_index", Value::Int(chunk)),
                ("file_index", Value::Int(file)),
            ]
        }
        _ => v2_values(info, episode),
    };
    filled(dir, "data_path", &info.data_path, &values)
}

/// The video file that holds `episode`'s frames of feature `key`.
pub fn video_file(
    dir: &Path,
    info: &Info,
    episode: &Episode,
    key: &str,
) -> Result<PathBuf, IngestError> {
    let template = info.video_path.as_deref().unwrap_or_default();
    let mut values = match (info.version, episode.videos.get(key)) {
        (Version::V3_0, Some(span)) => vec![
            ("chunk_index", Value::Int(span.chunk)),
            ("file_index", Value::Int(span.file)),
        ],
        (Version::V3_0, None) => {
            return Err(IngestError::invalid(
                &dir.join("meta/episodes").display().to_string(),
                format!("episode {}, videos/{key}", episode.index),
                "the episode has no span of this video feature",
            ))
        }
        (Version::V2_1, _) => v2_values(info, episode),
    };
    values.push(("video_key", Value::Text(key)));
    filled(dir, "video_path", template, &values)
}

/// v2.1's template values of `episode`: its chunk and index.
fn v2_values<'a>(info: &Info, episode: &Episode) -> Vec<(&'a str, Value<'a>)> {
    let chunk = episode.index / info.chunks_size as i64;
    vec![
        ("episode_chunk", Value::Int(chunk)),
        ("episode_index", Value::Int(episode.index)),
    ]
}

/// `template` (`info.json`'s `field`) filled, under `dir`: a path that would
/// leave `dir` (absolute, or climbing out with `..`) is refused.
fn filled(
    dir: &Path,
    field: &str,
    template: &str,
    values: &[(&str, Value<'_>)],
) -> Result<PathBuf, IngestError> {
    let info_file = dir.join("meta/info.json").display().to_string();
    let bad = |why: String| IngestError::invalid(&info_file, field, why);
    let relative = fill(template, values).map_err(|why| bad(format!("`{template}` {why}")))?;
    inside(dir, &relative).map_err(|why| bad(format!("`{template}` gives {why}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_as_python_formats_them() {
        let v3 = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
        let values = [
            ("video_key", Value::Text("observation.images.image")),
            ("chunk_index", Value::Int(0)),
            ("file_index", Value::Int(12)),
        ];
        assert_eq!(
            fill(v3, &values).unwrap(),
            "videos/observation.images.image/chunk-000/file-012.mp4"
        );
        let v2 = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet";
        let values = [
            ("episode_chunk", Value::Int(1)),
            ("episode_index", Value::Int(1042)),
        ];
        assert_eq!(
            fill(v2, &values).unwrap(),
            "data/chunk-001/episode_001042.parquet"
        );
        let err = fill("data/{shard}.parquet", &values).unwrap_err();
        assert!(err.to_string().contains("`shard`"), "{err}");
        assert!(fill("data/{episode_index:x}", &values).is_err());
        let err = fill("file-{episode_index:0100000d}", &values).unwrap_err();
        assert!(err.to_string().contains("100000 digits"), "{err}");
    }
}
