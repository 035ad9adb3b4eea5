//! Every source format ingest reads, in one table: its name on the command line and
//! in a pipeline file, what it reads, which settings it takes, and how its reader is
//! made. The CLI, the pipeline file and `rebuild` all go through [`FORMATS`], so a
//! new format is one [`SourceReader`] and one line here.

use crate::error::IngestError;
use crate::lerobot::{LerobotMapping, LerobotReader};
use crate::libero::LiberoReader;
use crate::mapping::{MappingError, TopicMapping};
use crate::mcap::McapReader;
use crate::source::SourceReader;
use std::fmt;
use std::path::Path;
use std::sync::Arc;

/// A setting a format may take beyond its files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// Which topics (mcap) or features (lerobot) feed which step fields (`--mapping`,
    /// and mcap's topic flags; `mapping` in a pipeline file).
    Mapping,
    /// Read a damaged file's complete part instead of refusing it (`--salvage`).
    Salvage,
    /// The most memory a file's decoded frames may take at once (`--frame-memory`).
    FrameMemory,
}

impl Setting {
    /// The setting as a flag / pipeline-file key names it.
    pub fn name(self) -> &'static str {
        match self {
            Setting::Mapping => "mapping",
            Setting::Salvage => "salvage",
            Setting::FrameMemory => "frame_memory",
        }
    }

    /// What a format that takes the setting does, for "only an mcap source ...".
    fn verb(self) -> &'static str {
        match self {
            Setting::Mapping => "takes a mapping",
            Setting::Salvage => "can be salvaged",
            Setting::FrameMemory => "takes a frame memory",
        }
    }
}

/// A format's mapping of its recordings onto the step columns ([`Setting::Mapping`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Mapping {
    /// An MCAP log's topics.
    Topics(TopicMapping),
    /// A LeRobot dataset's features.
    Features(LerobotMapping),
}

/// Which kind of [`Mapping`] a format takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MappingKind {
    /// It takes none.
    None,
    /// [`Mapping::Topics`], from a TOML file and the topic flags.
    Topics,
    /// [`Mapping::Features`], from a TOML file.
    Features,
}

/// The settings a reader is made with; those a format does not take must be unset.
#[derive(Debug, Clone, Default)]
pub struct ReaderSettings {
    /// The mapping ([`Setting::Mapping`]), of the kind the format takes.
    pub mapping: Option<Mapping>,
    /// [`Setting::Salvage`].
    pub salvage: bool,
    /// Bytes of decoded frames to keep at most ([`Setting::FrameMemory`]; `None`:
    /// the format's default).
    pub frame_memory: Option<usize>,
}

impl ReaderSettings {
    /// The settings that are set, in [`Setting`] order.
    pub fn given(&self) -> Vec<Setting> {
        let mut out = Vec::new();
        if self.mapping.is_some() {
            out.push(Setting::Mapping);
        }
        if self.salvage {
            out.push(Setting::Salvage);
        }
        if self.frame_memory.is_some() {
            out.push(Setting::FrameMemory);
        }
        out
    }
}

/// A format ingest reads: its name, the settings it takes, and how its reader is made.
pub struct SourceFormat {
    /// Its name in `raidstore ingest NAME` and in a pipeline file's `format`.
    pub name: &'static str,
    /// The article its name takes when said aloud ("an mcap source").
    pub article: &'static str,
    /// One line on what it reads, for help texts.
    pub about: &'static str,
    /// The settings it takes.
    pub settings: &'static [Setting],
    /// The settings it cannot do without.
    pub required: &'static [Setting],
    /// The kind of mapping it takes (where `settings` has [`Setting::Mapping`]).
    pub mapping: MappingKind,
    /// Makes the reader (the settings already checked against the two lists).
    build: fn(ReaderSettings) -> Result<Arc<dyn SourceReader>, RegistryError>,
}

impl fmt::Debug for SourceFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SourceFormat")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// Every format ingest reads.
pub static FORMATS: &[SourceFormat] = &[
    SourceFormat {
        name: "libero",
        article: "a",
        about: "LIBERO / robomimic HDF5 demo files",
        settings: &[],
        required: &[],
        mapping: MappingKind::None,
        build: |_| Ok(Arc::new(LiberoReader)),
    },
    SourceFormat {
        name: "mcap",
        article: "an",
        about: "ROS 2 MCAP logs, one episode per file unless split_on_gap",
        settings: &[Setting::Mapping, Setting::Salvage, Setting::FrameMemory],
        required: &[Setting::Mapping],
        mapping: MappingKind::Topics,
        build: mcap_reader,
    },
    SourceFormat {
        name: "lerobot",
        article: "a",
        about: "LeRobot dataset directories (v2.1 and v3.0; images or MP4 video)",
        settings: &[Setting::Mapping],
        required: &[],
        mapping: MappingKind::Features,
        build: lerobot_reader,
    },
];

/// The MCAP reader of `s` (its mapping checked).
fn mcap_reader(s: ReaderSettings) -> Result<Arc<dyn SourceReader>, RegistryError> {
    let Some(Mapping::Topics(mapping)) = s.mapping else {
        return Err(RegistryError::MappingKind { format: "mcap" });
    };
    let mut reader = McapReader::new(mapping)?.with_salvage(s.salvage);
    if let Some(bytes) = s.frame_memory {
        reader = reader.with_frame_memory(bytes);
    }
    Ok(Arc::new(reader))
}

/// The LeRobot reader of `s`: the Hub's LIBERO layout unless a mapping says otherwise.
fn lerobot_reader(s: ReaderSettings) -> Result<Arc<dyn SourceReader>, RegistryError> {
    let mapping = match s.mapping {
        None => LerobotMapping::default(),
        Some(Mapping::Features(m)) => m,
        Some(Mapping::Topics(_)) => return Err(RegistryError::MappingKind { format: "lerobot" }),
    };
    Ok(Arc::new(LerobotReader::new(mapping)))
}

/// Why a format or its settings were refused.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    /// No format has this name.
    #[error("unknown source format `{name}` (formats: {})", names().join(", "))]
    Unknown {
        /// The name asked for.
        name: String,
    },
    /// A setting the format does not take.
    #[error("only {} source {}", sources_taking(*setting), setting.verb())]
    NotTaken {
        /// The format asked for.
        format: &'static str,
        /// The setting it does not take.
        setting: Setting,
    },
    /// A setting the format needs is missing.
    #[error("{} {} source needs a {}", format.article, format.name, setting.name())]
    Missing {
        /// The format asked for.
        format: &'static SourceFormat,
        /// The setting it needs.
        setting: Setting,
    },
    /// The mapping cannot be used.
    #[error(transparent)]
    Mapping(#[from] MappingError),
    /// The mapping file cannot be read.
    #[error(transparent)]
    MappingFile(#[from] IngestError),
    /// A mapping of the other kind (topics for a lerobot source, or features for mcap).
    #[error("{format} takes a mapping of another kind")]
    MappingKind {
        /// The format asked for.
        format: &'static str,
    },
}

impl RegistryError {
    /// The setting the error is about, if it is about one.
    pub fn setting(&self) -> Option<Setting> {
        match self {
            RegistryError::NotTaken { setting, .. } | RegistryError::Missing { setting, .. } => {
                Some(*setting)
            }
            RegistryError::Mapping(_)
            | RegistryError::MappingFile(_)
            | RegistryError::MappingKind { .. } => Some(Setting::Mapping),
            RegistryError::Unknown { .. } => None,
        }
    }
}

/// "an mcap" (or "an mcap or a lerobot"): the formats that take `setting`.
fn sources_taking(setting: Setting) -> String {
    let takers: Vec<String> = FORMATS
        .iter()
        .filter(|f| f.settings.contains(&setting))
        .map(|f| format!("{} {}", f.article, f.name))
        .collect();
    takers.join(" or ")
}

/// The names of every format, in table order.
pub fn names() -> Vec<&'static str> {
    FORMATS.iter().map(|f| f.name).collect()
}

/// The format called `name`.
pub fn format(name: &str) -> Result<&'static SourceFormat, RegistryError> {
    FORMATS
        .iter()
        .find(|f| f.name == name)
        .ok_or_else(|| RegistryError::Unknown { name: name.into() })
}

impl SourceFormat {
    /// Checks the settings `given` against what the format takes and needs,
    /// without making the reader (a pipeline file is checked so at load).
    pub fn check(&'static self, given: &[Setting]) -> Result<(), RegistryError> {
        if let Some(&setting) = given.iter().find(|s| !self.settings.contains(s)) {
            return Err(RegistryError::NotTaken {
                format: self.name,
                setting,
            });
        }
        if let Some(&setting) = self.required.iter().find(|s| !given.contains(s)) {
            return Err(RegistryError::Missing {
                format: self,
                setting,
            });
        }
        Ok(())
    }

    /// The format's reader, made with `settings`.
    pub fn reader(
        &'static self,
        settings: ReaderSettings,
    ) -> Result<Arc<dyn SourceReader>, RegistryError> {
        self.check(&settings.given())?;
        (self.build)(settings)
    }

    /// The mapping in the TOML file at `path`, of the kind this format takes.
    pub fn read_mapping(&'static self, path: &Path) -> Result<Mapping, RegistryError> {
        match self.mapping {
            MappingKind::Topics => Ok(Mapping::Topics(TopicMapping::from_toml_file(path)?)),
            MappingKind::Features => Ok(Mapping::Features(LerobotMapping::from_toml_file(path)?)),
            MappingKind::None => Err(RegistryError::NotTaken {
                format: self.name,
                setting: Setting::Mapping,
            }),
        }
    }

    /// Whether the format takes `setting`.
    pub fn takes(&self, setting: Setting) -> bool {
        self.settings.contains(&setting)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping() -> TopicMapping {
        TopicMapping {
            image_topic: Some("/cam".into()),
            action_topic: Some("/act".into()),
            ..TopicMapping::default()
        }
    }

    #[test]
    fn every_format_is_found_by_its_name_and_makes_its_reader() {
        let libero = format("libero").unwrap().reader(ReaderSettings::default());
        assert_eq!(libero.unwrap().format(), crate::libero::FORMAT);
        let settings = ReaderSettings {
            mapping: Some(Mapping::Topics(mapping())),
            ..ReaderSettings::default()
        };
        let mcap = format("mcap").unwrap().reader(settings).unwrap();
        assert_eq!(mcap.format(), crate::mcap::FORMAT);
        let lerobot = format("lerobot").unwrap().reader(ReaderSettings::default());
        assert_eq!(lerobot.unwrap().format(), crate::lerobot::FORMAT);
        let err = format("parquet").unwrap_err().to_string();
        assert_eq!(
            err,
            "unknown source format `parquet` (formats: libero, mcap, lerobot)"
        );
    }

    #[test]
    fn a_setting_the_format_does_not_take_or_needs_is_named() {
        let salvaged = ReaderSettings {
            salvage: true,
            ..ReaderSettings::default()
        };
        let err = format("libero")
            .unwrap()
            .check(&salvaged.given())
            .unwrap_err();
        assert_eq!(err.to_string(), "only an mcap source can be salvaged");
        assert_eq!(err.setting(), Some(Setting::Salvage));
        let mapped = ReaderSettings {
            mapping: Some(Mapping::Topics(mapping())),
            ..ReaderSettings::default()
        };
        let err = format("libero")
            .unwrap()
            .check(&mapped.given())
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "only an mcap or a lerobot source takes a mapping"
        );
        let topics_for_lerobot = format("lerobot").unwrap().reader(mapped);
        assert!(matches!(
            topics_for_lerobot,
            Err(RegistryError::MappingKind { format: "lerobot" })
        ));
        let err = format("mcap")
            .unwrap()
            .check(&salvaged.given())
            .unwrap_err();
        assert_eq!(err.to_string(), "an mcap source needs a mapping");
    }

    #[test]
    fn a_mapping_without_an_action_topic_is_refused_by_the_reader() {
        let settings = ReaderSettings {
            mapping: Some(Mapping::Topics(TopicMapping {
                image_topic: Some("/cam".into()),
                ..TopicMapping::default()
            })),
            ..ReaderSettings::default()
        };
        let Err(err) = format("mcap").unwrap().reader(settings) else {
            panic!("a mapping without an action topic made a reader");
        };
        assert!(
            matches!(err, RegistryError::Mapping(MappingError::NoActionTopic)),
            "{err}"
        );
    }
}
