//! The pipeline file of `raidstore rebuild` (TOML): where new demos land, which
//! encoders featurise them, which banks are rebuilt from them, and which tags
//! move. Relative paths are relative to the file's folder.
//!
//! ```toml
//! [[source]]
//! format = "libero"                 # a format of ingest's registry: libero, mcap
//!                                   # (mcap needs `mapping`, a topic mapping file)
//! paths = ["demos/*.hdf5"]          # files, folders or globs, or s3:// prefixes
//!                                   # and key globs ("s3://bucket/demos/**/*.hdf5")
//! dataset = "libero_spatial"        # optional: else each file's own
//! # salvage = true                  # mcap only: read crashed recordings' complete part
//! # replace = true                  # a source changed in place supersedes its old version
//!
//! [[encoder]]
//! encoder = "builtin"               # builtin, a spec file, or a registered name
//!
//! [[bank]]
//! name = "spatial"
//! dataset = "libero_spatial"
//! demos_per_task = 50
//!
//! [tags]
//! nightly = true                    # move `nightly`
//! dated = true                      # and `nightly-YYYY-MM-DD`
//! timezone = "UTC"                  # whose calendar date the dated tag takes
//! ```

use crate::error::{ConfigError, FieldError, ServiceError};
use raid_ingest::registry::{self, Setting};
use raid_schemas::bank::Selection;
use raid_schemas::ids::EncoderId;
use raid_schemas::{Alignment, Protocol};
use serde::Deserialize;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// A parsed pipeline file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Where demos come from.
    #[serde(default, rename = "source")]
    pub sources: Vec<SourceSpec>,
    /// Encoders whose feature columns are kept up to date.
    #[serde(default, rename = "encoder")]
    pub encoders: Vec<EncoderSpec>,
    /// Banks rebuilt from the tables.
    #[serde(default, rename = "bank")]
    pub banks: Vec<BankSpec>,
    /// Tags moved to each bank's new snapshot.
    #[serde(default)]
    pub tags: TagSpec,
    /// The rebuild lease.
    #[serde(default)]
    pub lease: LeaseSpec,
}

/// The tag a rebuild moves (and the stem of its dated tags).
pub const NIGHTLY: &str = "nightly";

/// What a source path names: a local path or glob, or an object-store URL.
pub(crate) fn is_url(path: &str) -> bool {
    path.contains("://")
}

/// One source of demos.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    /// The name of a format of ingest's registry (`raid_ingest::registry`).
    pub format: String,
    /// Files, folders or glob patterns.
    pub paths: Vec<String>,
    /// Dataset name for every file (default: what each file says).
    pub dataset: Option<String>,
    /// Mapping file of an MCAP source (topics, TOML) or a LeRobot one (features).
    pub mapping: Option<PathBuf>,
    /// Read truncated or damaged MCAP logs up to their first damaged record
    /// instead of refusing them (`ingest mcap --salvage`).
    #[serde(default)]
    pub salvage: bool,
    /// Let a source whose content changed at a path (or URL) it was ingested from
    /// supersede the old version (`ingest --replace`); without it such a source
    /// is refused as changed.
    #[serde(default)]
    pub replace: bool,
}

/// One encoder to keep featurised.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderSpec {
    /// `builtin`, an encoder spec file, or a registered name or id.
    #[serde(default = "builtin")]
    pub encoder: String,
    /// Name to register a spec file under.
    pub name: Option<String>,
    /// Camera whose frames it encodes.
    #[serde(default = "default_camera")]
    pub camera: String,
}

/// One bank: a name plus the selection of `raidstore bank build`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BankSpec {
    /// Bank name.
    pub name: String,
    /// Dataset to select from.
    pub dataset: String,
    /// Encoder of the keys.
    #[serde(default = "builtin")]
    pub encoder: String,
    /// Camera of the features.
    #[serde(default = "default_camera")]
    pub camera: String,
    /// Tasks, e.g. `0-9` (default: all).
    pub tasks: Option<String>,
    /// Episodes per task.
    pub demos_per_task: Option<usize>,
    /// Episodes in all, spread over the tasks.
    pub demos: Option<usize>,
    /// Fraction of each task's episodes held out for validation.
    #[serde(default = "default_val_fraction")]
    pub val_fraction: f64,
    /// Seed of the selection order.
    #[serde(default)]
    pub seed: u64,
    /// Which action a transition carries.
    #[serde(default)]
    pub alignment: Alignment,
    /// `honest` or `paper`.
    #[serde(default)]
    pub protocol: Protocol,
}

/// Which tags a rebuild moves.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagSpec {
    /// Move the `nightly` tag.
    #[serde(default = "yes")]
    pub nightly: bool,
    /// Move a dated tag, `nightly-YYYY-MM-DD` (the rebuild's start date in `timezone`).
    #[serde(default = "yes")]
    pub dated: bool,
    /// The IANA time zone of the dated tag's date (default UTC): a rebuild at
    /// 00:30 in Berlin is that day's, not the previous day's as in UTC.
    #[serde(default = "utc")]
    pub timezone: String,
}

impl TagSpec {
    /// The dated tag of a rebuild that started at `start`.
    pub fn dated_tag(&self, start: chrono::DateTime<chrono::Utc>) -> String {
        let tz: chrono_tz::Tz = self.timezone.parse().expect("checked at load");
        let date = start.with_timezone(&tz).format("%Y-%m-%d");
        format!("{NIGHTLY}-{date}")
    }
}

impl Default for TagSpec {
    fn default() -> Self {
        TagSpec {
            nightly: true,
            dated: true,
            timezone: utc(),
        }
    }
}

/// How long a rebuild holds its lease, and how long another waits for it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaseSpec {
    /// Seconds a lease holds unless renewed (renewed every third of it while a rebuild runs).
    #[serde(default = "default_ttl")]
    pub ttl_seconds: u64,
    /// Seconds a second rebuild waits for the lease before it exits (0: exit at once).
    #[serde(default)]
    pub wait_seconds: u64,
}

/// The longest lease a pipeline file may ask for: 30 days. A holder that crashes
/// keeps every later rebuild out until its lease expires, so a longer one only
/// locks the store for longer (and times that far out overflow the clock).
pub const MAX_TTL_SECONDS: u64 = 30 * 24 * 3600;

impl LeaseSpec {
    /// The lease's ttl, checked to be between 1 s and [`MAX_TTL_SECONDS`]; the error
    /// names the key.
    pub fn ttl(&self) -> Result<chrono::Duration, FieldError> {
        let s = self.ttl_seconds;
        let out_of_range = || {
            FieldError::new(
                "lease.ttl_seconds",
                format!("{s} is out of range (1 to {MAX_TTL_SECONDS}, 30 days)"),
            )
        };
        if !(1..=MAX_TTL_SECONDS).contains(&s) {
            return Err(out_of_range());
        }
        // In range, so it fits an i64 and a chrono duration.
        chrono::Duration::try_seconds(s as i64).ok_or_else(out_of_range)
    }
}

impl Default for LeaseSpec {
    fn default() -> Self {
        LeaseSpec {
            ttl_seconds: default_ttl(),
            wait_seconds: 0,
        }
    }
}

fn builtin() -> String {
    "builtin".into()
}
fn default_camera() -> String {
    raid_store::session::DEFAULT_CAMERA.into()
}
fn default_val_fraction() -> f64 {
    0.2
}
fn yes() -> bool {
    true
}
fn utc() -> String {
    "UTC".into()
}
fn default_ttl() -> u64 {
    3600
}

/// A pipeline file as loaded: the config (paths made absolute) and its sha256.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// The parsed config, its paths made absolute against the file's folder.
    pub config: PipelineConfig,
    /// sha256 of the file's bytes.
    pub sha256: String,
    /// The file.
    pub path: PathBuf,
}

impl PipelineConfig {
    /// Reads and checks `path`; every error names the file and the field.
    pub fn load(path: &Path) -> Result<LoadedConfig, ServiceError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|error| ConfigError::Read {
            file: file.clone(),
            error,
        })?;
        let text = std::str::from_utf8(&bytes).map_err(|error| ConfigError::NotUtf8 {
            file: file.clone(),
            error,
        })?;
        let mut config: PipelineConfig =
            toml::from_str(text).map_err(|error| ConfigError::Toml {
                file: file.clone(),
                error,
            })?;
        config
            .check()
            .map_err(|error| ConfigError::Invalid { file, error })?;
        let base = path.parent().unwrap_or(Path::new("."));
        config.resolve_paths(base);
        Ok(LoadedConfig {
            config,
            sha256: hex::encode(Sha256::digest(&bytes)),
            path: path.to_path_buf(),
        })
    }

    /// The checks serde cannot make, each naming the field.
    fn check(&self) -> Result<(), FieldError> {
        for (i, s) in self.sources.iter().enumerate() {
            s.check(i)?;
        }
        let mut names = std::collections::HashSet::new();
        for (i, b) in self.banks.iter().enumerate() {
            b.check(i)?;
            if !names.insert(&b.name) {
                return Err(FieldError::new(
                    format!("bank[{i}].name"),
                    format!("`{}` appears twice", b.name),
                ));
            }
        }
        if let Err(e) = self.tags.timezone.parse::<chrono_tz::Tz>() {
            return Err(FieldError::new(
                "tags.timezone",
                format!(
                    "`{}`: {e} (an IANA name such as Europe/Berlin)",
                    self.tags.timezone
                ),
            ));
        }
        self.lease.ttl()?;
        Ok(())
    }

    /// Makes the sources' paths and mappings, and spec-file encoders, absolute.
    fn resolve_paths(&mut self, base: &Path) {
        let abs = |p: &str| -> String {
            if Path::new(p).is_absolute() {
                p.to_string()
            } else {
                base.join(p).display().to_string()
            }
        };
        for s in &mut self.sources {
            s.paths = s
                .paths
                .iter()
                .map(|p| if is_url(p) { p.clone() } else { abs(p) })
                .collect();
            s.mapping = s.mapping.as_ref().map(|m| base.join(m));
        }
        let is_file = raid_features::onnx::has_spec_extension;
        for e in &mut self.encoders {
            if is_file(&e.encoder) {
                e.encoder = abs(&e.encoder);
            }
        }
        for b in &mut self.banks {
            if is_file(&b.encoder) {
                b.encoder = abs(&b.encoder);
            }
        }
    }
}

/// A source URL must name a bucket of an object store this build reads; the
/// problem otherwise.
fn object_url_problem(p: &str) -> Option<String> {
    let url = match url::Url::parse(p) {
        Ok(url) => url,
        Err(e) => return Some(e.to_string()),
    };
    if !matches!(url.scheme(), "s3" | "s3a") {
        return Some(format!(
            "unsupported scheme `{}` (sources are local paths or s3:// URLs)",
            url.scheme()
        ));
    }
    url.host_str()
        .is_none_or(str::is_empty)
        .then(|| "no bucket".to_string())
}

impl SourceSpec {
    /// The settings of ingest's registry this source gives.
    pub fn settings(&self) -> Vec<Setting> {
        let mut given = Vec::new();
        if self.mapping.is_some() {
            given.push(Setting::Mapping);
        }
        if self.salvage {
            given.push(Setting::Salvage);
        }
        given
    }

    /// Checks source `i`: its paths, its format, and the settings the format takes.
    fn check(&self, i: usize) -> Result<(), FieldError> {
        if self.paths.is_empty() {
            return Err(FieldError::new(format!("source[{i}].paths"), "empty"));
        }
        for p in self.paths.iter().filter(|p| is_url(p)) {
            if let Some(problem) = object_url_problem(p) {
                return Err(FieldError::new(
                    format!("source[{i}].paths"),
                    format!("`{p}`: {problem}"),
                ));
            }
        }
        let format = registry::format(&self.format)
            .map_err(|e| FieldError::new(format!("source[{i}].format"), e))?;
        format.check(&self.settings()).map_err(|e| {
            let setting = e.setting().map_or("format", Setting::name);
            FieldError::new(format!("source[{i}].{setting}"), e)
        })
    }
}

impl BankSpec {
    /// Checks bank `i`'s name, fraction, sizes and tasks (not the uniqueness of its
    /// name, which needs the others).
    fn check(&self, i: usize) -> Result<(), FieldError> {
        raid_schemas::bank::check_name("bank", &self.name)
            .map_err(|e| FieldError::new(format!("bank[{i}].name"), e))?;
        if !(0.0..1.0).contains(&self.val_fraction) {
            return Err(FieldError::new(
                format!("bank[{i}].val_fraction"),
                format!("{} is not in [0, 1)", self.val_fraction),
            ));
        }
        if self.demos.is_some() && self.demos_per_task.is_some() {
            return Err(FieldError::new(
                format!("bank[{i}]"),
                "give demos or demos_per_task, not both",
            ));
        }
        if let Some(t) = &self.tasks {
            raid_bank::selection::parse_tasks(t)
                .map_err(|e| FieldError::new(format!("bank[{i}].tasks"), e))?;
        }
        Ok(())
    }

    /// The selection `bank build` would make of this spec, with the encoder's id.
    pub fn selection(&self, encoder_id: EncoderId) -> Selection {
        Selection {
            dataset: self.dataset.clone(),
            encoder_id,
            camera: self.camera.clone(),
            tasks: self
                .tasks
                .as_deref()
                .map(|t| raid_bank::selection::parse_tasks(t).expect("checked at load")),
            demos_per_task: self.demos_per_task,
            demos: self.demos,
            val_fraction: self.val_fraction,
            seed: self.seed,
            alignment: self.alignment,
            protocol: self.protocol,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<LoadedConfig, ServiceError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pipeline.toml");
        std::fs::write(&path, text).unwrap();
        PipelineConfig::load(&path)
    }

    #[test]
    fn a_full_file_parses_with_defaults_and_absolute_paths() {
        let c = load(
            "[[source]]\nformat = \"libero\"\npaths = [\"demos/*.hdf5\"]\n\
             [[source]]\nformat = \"libero\"\npaths = [\"s3://bucket/demos/*.hdf5\"]\n\
             [[encoder]]\n[[bank]]\nname = \"b\"\ndataset = \"d\"\ntasks = \"0-1\"\n",
        )
        .unwrap();
        let cfg = c.config;
        assert!(Path::new(&cfg.sources[0].paths[0]).is_absolute());
        assert_eq!(
            cfg.sources[1].paths[0], "s3://bucket/demos/*.hdf5",
            "URLs stay as given"
        );
        assert_eq!(cfg.encoders[0].encoder, "builtin");
        assert_eq!(cfg.banks[0].val_fraction, 0.2);
        assert_eq!(cfg.banks[0].protocol, Protocol::Honest);
        assert!(cfg.tags.nightly && cfg.tags.dated);
        assert_eq!(cfg.lease.ttl_seconds, 3600);
        assert_eq!(c.sha256.len(), 64);
    }

    #[test]
    fn bad_fields_are_named() {
        let cases = [
            ("[[bank]]\nname = \"b\"\ndataset = \"d\"\nprotocl = \"x\"\n", "protocl"),
            ("[[source]]\nformat = \"mcap\"\npaths = [\"a\"]\n", "source[0].mapping"),
            ("[[source]]\nformat = \"libero\"\npaths = []\n", "source[0].paths"),
            ("[[source]]\nformat = \"libero\"\npaths = [\"a\"]\nsalvage = true\n", "source[0].salvage"),
            ("[[source]]\nformat = \"libero\"\npaths = [\"gs://b/x\"]\n", "unsupported scheme `gs`"),
            ("[[source]]\nformat = \"libero\"\npaths = [\"s3:///x\"]\n", "no bucket"),
            ("[[bank]]\nname = \"b\"\ndataset = \"d\"\nval_fraction = 1.5\n", "val_fraction"),
            ("[[bank]]\nname = \"b\"\ndataset = \"d\"\ntasks = \"3-1\"\n", "bank[0].tasks"),
            ("[[bank]]\nname = \"b\"\ndataset = \"d\"\n[[bank]]\nname = \"b\"\ndataset = \"e\"\n", "twice"),
            ("[lease]\nttl_seconds = 0\n", "lease.ttl_seconds"),
            ("[lease]\nttl_seconds = 100000000000000\n", "lease.ttl_seconds"),
            ("[lease]\nttl_seconds = 9223372036854775807\n", "lease.ttl_seconds"),
            ("[lease]\nttl_seconds = 2592001\n", "lease.ttl_seconds"),
            ("[tags]\ntimezone = \"Mars/Olympus\"\n", "tags.timezone"),
        ];
        for (text, needle) in cases {
            let err = load(text).unwrap_err().to_string();
            assert!(err.contains("pipeline.toml"), "{err}");
            assert!(err.contains(needle), "{needle}: {err}");
        }
    }

    #[test]
    fn a_lease_ttl_is_bounded_to_thirty_days() {
        let ttl = |s: u64| load(&format!("[lease]\nttl_seconds = {s}\n"));
        let month = ttl(MAX_TTL_SECONDS).unwrap().config.lease;
        assert_eq!(month.ttl().unwrap(), chrono::Duration::days(30));
        for huge in [MAX_TTL_SECONDS + 1, 100_000_000_000_000, i64::MAX as u64] {
            let err = ttl(huge).unwrap_err().to_string();
            assert!(
                err.contains("lease.ttl_seconds") && err.contains("30 days"),
                "{err}"
            );
        }
    }

    #[test]
    fn the_dated_tag_takes_the_date_of_its_time_zone() {
        let start = chrono::DateTime::parse_from_rfc3339("2026-12-16T23:30:00Z")
            .unwrap()
            .with_timezone(&chrono::Utc);
        let mut tags = TagSpec::default();
        assert_eq!(tags.dated_tag(start), "nightly-2026-12-16");
        tags.timezone = "Europe/Berlin".into();
        assert_eq!(
            tags.dated_tag(start),
            "nightly-2026-12-17",
            "00:30 in Berlin"
        );
    }
}
