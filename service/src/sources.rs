//! The sources of a rebuild: which of a source's files are new since the last
//! rebuild, and ingesting just those. A local file is known by its stat (path,
//! size, modification and status change times, inode); an object under a bucket
//! prefix by its URL, size, last-modified time and entity tag, and it is fetched
//! to a local copy only when it is new. Neither kind is opened when it is known.

use crate::config::{is_url, SourceSpec};
use crate::error::{FieldError, ServiceError};
use crate::remote_datasets::{remote_datasets, RemoteDataset};
use raid_ingest::registry::{self, ReaderSettings};
use raid_ingest::{ingest_paths, FileOutcome, IngestOptions, SourceLayout, SourceReader};
use raid_schemas::{KnownFile, RebuildRecord};
use raid_store::remote::{fetch_remote, list_remote, RemoteObject};
use raid_store::Store;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use url::Url;

/// New objects fetched (and their local copies kept) at a time, so a night with
/// many new demos never needs room for all of them at once.
const FETCH_BATCH: usize = 16;

/// One source's files as a rebuild found them: the known ones are recorded as
/// unchanged, the new ones wait for [`ingest_planned`].
pub(crate) struct Planned<'a> {
    source: &'a SourceSpec,
    reader: Arc<dyn SourceReader>,
    local: Vec<NewFile>,
    remote: Vec<(RemoteObject, KnownFile)>,
    datasets: Vec<(RemoteDataset, KnownFile)>,
}

/// Lists one source's files (local files, folders and globs, then bucket prefixes
/// and key globs) and records those still as `known` as unchanged. A path that
/// names nothing (a missing file or folder, a glob or URL that matches nothing) is
/// an error naming it; an empty folder is not.
pub(crate) async fn plan_source<'a>(
    index: usize,
    source: &'a SourceSpec,
    known: &HashSet<KnownFile>,
    record: &mut RebuildRecord,
) -> Result<Planned<'a>, ServiceError> {
    let reader = reader_of(index, source)?;
    let (urls, paths): (Vec<&String>, Vec<&String>) = source.paths.iter().partition(|p| is_url(p));
    let mut local = Vec::new();
    for file in raid_ingest::job::expand_sources(&expand_globs(&paths)?, reader.as_ref())? {
        match known_file(&file) {
            Some(k) if known.contains(&k) => record_unchanged(record, k),
            k => local.push(NewFile {
                local: file,
                uri: None,
                known: k,
            }),
        }
    }
    let mut remote = Vec::new();
    let mut datasets = Vec::new();
    for pattern in urls {
        if let SourceLayout::Directory { marker } = reader.layout() {
            for d in remote_datasets(pattern, marker).await? {
                match d.known() {
                    k if known.contains(&k) => record_unchanged(record, k),
                    k => datasets.push((d, k)),
                }
            }
            continue;
        }
        for object in matching_objects(pattern, reader.extensions()).await? {
            let k = known_object(&object);
            if known.contains(&k) {
                record_unchanged(record, k);
            } else {
                remote.push((object, k));
            }
        }
    }
    Ok(Planned {
        source,
        reader,
        local,
        remote,
        datasets,
    })
}

/// Ingests a planned source's new files: local ones at once, objects fetched a
/// batch at a time. Bad files are recorded, not fatal.
pub(crate) async fn ingest_planned(
    store: &Store,
    planned: Planned<'_>,
    progress: bool,
    record: &mut RebuildRecord,
) -> Result<(), ServiceError> {
    let ingest = Ingest {
        store,
        reader: &planned.reader,
        dataset: planned.source.dataset.as_deref(),
        replace: planned.source.replace,
        progress,
    };
    ingest.files(planned.local, record).await?;
    ingest.objects(planned.remote, record).await?;
    ingest.datasets(planned.datasets, record).await
}

/// The reader of a source's format, made through ingest's registry (a mapping
/// file read here).
fn reader_of(index: usize, source: &SourceSpec) -> Result<Arc<dyn SourceReader>, ServiceError> {
    let bad = |error| ServiceError::Reader { index, error };
    let format = registry::format(&source.format).map_err(bad)?;
    let mapping = match &source.mapping {
        Some(path) => Some(format.read_mapping(path).map_err(bad)?),
        None => None,
    };
    let settings = ReaderSettings {
        mapping,
        salvage: source.salvage,
        frame_memory: None,
    };
    format.reader(settings).map_err(bad)
}

/// Why a source path names nothing: a parser's error, or a sentence.
type Problem = Box<dyn std::error::Error + Send + Sync>;

/// A file that is still exactly as the last rebuild found it: seen, not read.
fn record_unchanged(record: &mut RebuildRecord, k: KnownFile) {
    record.files_seen += 1;
    record.files_unchanged += 1;
    record.files_known.push(k);
}

/// A file to read: where it is on disk, the URL it was fetched from, and how it
/// is known to the next rebuild (`None`: it could not be stat'ed).
struct NewFile {
    local: PathBuf,
    uri: Option<String>,
    known: Option<KnownFile>,
}

impl NewFile {
    /// The name the report gives it: its URL, else its path.
    fn name(&self) -> String {
        self.uri
            .clone()
            .unwrap_or_else(|| self.local.display().to_string())
    }
}

/// One source's ingest settings.
struct Ingest<'a> {
    store: &'a Store,
    reader: &'a Arc<dyn SourceReader>,
    dataset: Option<&'a str>,
    replace: bool,
    progress: bool,
}

impl Ingest<'_> {
    /// Ingests `files` and records each outcome under the file's name.
    async fn files(
        &self,
        files: Vec<NewFile>,
        record: &mut RebuildRecord,
    ) -> Result<(), ServiceError> {
        if files.is_empty() {
            return Ok(());
        }
        let paths: Vec<PathBuf> = files.iter().map(|f| f.local.clone()).collect();
        let uris = files
            .iter()
            .filter_map(|f| Some((f.local.clone(), f.uri.clone()?)))
            .collect();
        let opts = IngestOptions {
            dataset: self.dataset.map(str::to_string),
            progress: self.progress,
            uris,
            replace: self.replace,
            ..Default::default()
        };
        let report = ingest_paths(self.store, self.reader.clone(), &paths, &opts).await?;
        let mut by_path: HashMap<PathBuf, NewFile> =
            files.into_iter().map(|f| (f.local.clone(), f)).collect();
        record.files_seen += report.files.len();
        for (path, outcome) in report.files {
            let file = by_path.remove(&path).unwrap_or(NewFile {
                local: path,
                uri: None,
                known: None,
            });
            match outcome {
                FileOutcome::Ingested {
                    episodes,
                    steps,
                    superseded,
                    ..
                } => {
                    record.sources_superseded.extend(superseded);
                    record.files_ingested.push(file.name());
                    record.episodes_added += episodes;
                    record.steps_added += steps;
                    record.files_known.extend(file.known);
                }
                FileOutcome::AlreadyIngested { .. } => {
                    record.files_already_ingested += 1;
                    record.files_known.extend(file.known);
                }
                FileOutcome::Failed(e) => {
                    // A fetched copy's errors name the object, not the temporary file.
                    let why = e
                        .to_string()
                        .replace(&file.local.display().to_string(), &file.name());
                    record.files_failed.push((file.name(), why));
                }
            }
        }
        Ok(())
    }

    /// Ingests new objects, fetched a batch at a time.
    async fn objects(
        &self,
        new: Vec<(RemoteObject, KnownFile)>,
        record: &mut RebuildRecord,
    ) -> Result<(), ServiceError> {
        for batch in new.chunks(FETCH_BATCH) {
            let dir = tempfile::tempdir().map_err(|error| ServiceError::Io {
                what: "cannot make a folder for fetched sources".into(),
                error,
            })?;
            let mut files = Vec::new();
            for (i, (object, k)) in batch.iter().enumerate() {
                match fetch_to(object, &dir.path().join(i.to_string())).await {
                    Ok(local) => files.push(NewFile {
                        local,
                        uri: Some(object.url.to_string()),
                        known: Some(k.clone()),
                    }),
                    Err(e) => {
                        record.files_seen += 1;
                        record
                            .files_failed
                            .push((object.url.to_string(), e.to_string()));
                    }
                }
            }
            self.files(files, record).await?;
        }
        Ok(())
    }
}

impl Ingest<'_> {
    /// Ingests new datasets of a bucket, each fetched whole into a folder of its
    /// own, one at a time (a dataset may be large).
    async fn datasets(
        &self,
        new: Vec<(RemoteDataset, KnownFile)>,
        record: &mut RebuildRecord,
    ) -> Result<(), ServiceError> {
        for (dataset, k) in new {
            let dir = tempfile::tempdir().map_err(|error| ServiceError::Io {
                what: "cannot make a folder for a fetched dataset".into(),
                error,
            })?;
            match dataset.fetch_into(dir.path()).await {
                Ok(local) => {
                    let file = NewFile {
                        local,
                        uri: Some(dataset.url.to_string()),
                        known: Some(k),
                    };
                    self.files(vec![file], record).await?;
                }
                Err(e) => {
                    record.files_seen += 1;
                    record
                        .files_failed
                        .push((dataset.url.to_string(), e.to_string()));
                }
            }
        }
        Ok(())
    }
}

/// Fetches `object` into folder `dir` under its own file name (readers and their
/// errors go by the name).
async fn fetch_to(object: &RemoteObject, dir: &Path) -> Result<PathBuf, ServiceError> {
    std::fs::create_dir_all(dir).map_err(|error| ServiceError::Io {
        what: dir.display().to_string(),
        error,
    })?;
    let name = object.key().rsplit('/').next().unwrap_or("source");
    let local = dir.join(name);
    fetch_remote(object, &local).await?;
    Ok(local)
}

/// The objects a bucket pattern names, sorted by key. A URL without glob
/// characters is a prefix (its objects with the reader's extensions, as a local
/// folder) or a single object; one with them (`s3://b/demos/*/*.hdf5`) matches keys,
/// with `*` and `?` never crossing a `/` and `**` any number of folders.
async fn matching_objects(
    pattern: &str,
    extensions: &[&str],
) -> Result<Vec<RemoteObject>, ServiceError> {
    let bad =
        |why: Problem| ServiceError::from(FieldError::new(format!("source path `{pattern}`"), why));
    let url = Url::parse(pattern).map_err(|e| bad(e.into()))?;
    let key = url.path().trim_start_matches('/').to_string();
    let Some(glob_at) = glob_start(&key) else {
        let listed = list_remote(&url).await?;
        if listed.is_empty() && !key.is_empty() && !key.ends_with('/') {
            // Not a prefix: perhaps one object. List its folder and keep it alone.
            let parent = url.join(".").map_err(|e| bad(e.into()))?;
            let mut one = list_remote(&parent).await?;
            one.retain(|o| o.key() == key);
            if one.is_empty() {
                return Err(bad("no such object, and no object under it".into()));
            }
            return Ok(one);
        }
        if listed.is_empty() {
            return Err(bad("no object under this prefix".into()));
        }
        return Ok(listed
            .into_iter()
            .filter(|o| has_extension(o.key(), extensions))
            .collect());
    };
    let glob = glob::Pattern::new(&key).map_err(|e| bad(e.into()))?;
    let literal = &key[..glob_at];
    let folder = &literal[..literal.rfind('/').map_or(0, |i| i + 1)];
    let mut prefix = url.clone();
    prefix.set_path(&format!("/{folder}"));
    let options = glob::MatchOptions {
        require_literal_separator: true,
        ..Default::default()
    };
    let matched: Vec<RemoteObject> = list_remote(&prefix)
        .await?
        .into_iter()
        .filter(|o| glob.matches_with(o.key(), options))
        .collect();
    if matched.is_empty() {
        return Err(bad("matches no object".into()));
    }
    Ok(matched)
}

/// Whether `key` ends in one of `extensions`, as ingest's folder search decides.
fn has_extension(key: &str, extensions: &[&str]) -> bool {
    raid_ingest::job::has_extension(Path::new(key), extensions)
}

/// Where a source path's glob pattern starts (`None`: a folder, file or prefix).
fn glob_start(path: &str) -> Option<usize> {
    path.find(['*', '?', '['])
}

/// An object as the next rebuild will know it: an object rewritten since has a
/// new entity tag and modification time.
fn known_object(object: &RemoteObject) -> KnownFile {
    KnownFile {
        path: object.url.to_string(),
        bytes: object.size,
        mtime_ns: object
            .last_modified
            .timestamp_nanos_opt()
            .map_or(0, i128::from),
        ctime_ns: 0,
        inode: 0,
        etag: object.e_tag.clone(),
    }
}

/// `path` as it is on disk now (`None`: it cannot be stat'ed; it is read, and
/// ingest reports why it fails). A directory source (a LeRobot dataset) is never
/// known by its stat, which misses a file rewritten inside it: it is hashed
/// each rebuild, and its sha256 makes an unchanged one a no-op.
fn known_file(path: &Path) -> Option<KnownFile> {
    let meta = std::fs::metadata(path).ok()?;
    if meta.is_dir() {
        return None;
    }
    let mtime = meta.modified().ok()?;
    let mtime_ns = match mtime.duration_since(std::time::UNIX_EPOCH) {
        Ok(d) => d.as_nanos() as i128,
        Err(e) => -(e.duration().as_nanos() as i128),
    };
    let abs = std::path::absolute(path).ok()?;
    let (ctime_ns, inode) = status_change(&meta);
    Some(KnownFile {
        path: abs.display().to_string(),
        bytes: meta.len(),
        mtime_ns,
        ctime_ns,
        inode,
        etag: None,
    })
}

/// The status change time (ns) and inode of a file.
#[cfg(unix)]
fn status_change(meta: &std::fs::Metadata) -> (i128, u64) {
    use std::os::unix::fs::MetadataExt;
    (
        i128::from(meta.ctime()) * 1_000_000_000 + i128::from(meta.ctime_nsec()),
        meta.ino(),
    )
}

/// Platforms without them: size and modification time only.
#[cfg(not(unix))]
fn status_change(_: &std::fs::Metadata) -> (i128, u64) {
    (0, 0)
}

/// The paths a local source names: globs expanded (sorted), folders and plain
/// paths kept as they are (ingest searches folders and lists each file once). A
/// path that does not exist, or a glob that matches nothing, is an error naming
/// it, as `ingest` refuses it; a dangling link is kept, to fail alone when read.
fn expand_globs(paths: &[&String]) -> Result<Vec<PathBuf>, ServiceError> {
    let bad = |p: &str, why: Problem| {
        ServiceError::from(FieldError::new(format!("source path `{p}`"), why))
    };
    let mut out: Vec<PathBuf> = Vec::new();
    for p in paths {
        if glob_start(p).is_some() {
            let matches = glob::glob(p).map_err(|e| bad(p, e.into()))?;
            let mut found: Vec<PathBuf> = matches.filter_map(Result::ok).collect();
            if found.is_empty() {
                return Err(bad(p, "matches no file".into()));
            }
            found.sort();
            out.extend(found);
        } else if Path::new(p.as_str()).symlink_metadata().is_ok() {
            out.push(PathBuf::from(p.as_str()));
        } else {
            return Err(bad(p, "no such file or folder".into()));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch_r(from: &Path, to: &Path) {
        let ok = std::process::Command::new("touch")
            .arg("-r")
            .args([from, to])
            .status()
            .unwrap()
            .success();
        assert!(ok);
    }

    #[test]
    fn a_file_rewritten_in_place_is_not_the_known_file_even_with_its_mtime_restored() {
        let dir = tempfile::tempdir().unwrap();
        let (f, stamp) = (dir.path().join("a.hdf5"), dir.path().join("stamp"));
        std::fs::write(&f, b"first").unwrap();
        std::fs::write(&stamp, b"").unwrap();
        let before = known_file(&f).unwrap();
        assert_eq!(known_file(&f).unwrap(), before, "stat is stable");
        touch_r(&f, &stamp);
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&f, b"other").unwrap(); // same size
        touch_r(&stamp, &f); // the old mtime back
        let after = known_file(&f).unwrap();
        assert_eq!(
            (after.bytes, after.mtime_ns),
            (before.bytes, before.mtime_ns)
        );
        assert_ne!(after, before, "the status change time gives it away");
    }

    #[test]
    fn an_object_rewritten_with_the_same_size_and_time_is_known_by_its_entity_tag() {
        let object = |tag: &str| RemoteObject {
            url: Url::parse("s3://b/demos/a.hdf5").unwrap(),
            size: 10,
            last_modified: chrono::DateTime::from_timestamp(1_700_000_000, 0).unwrap(),
            e_tag: Some(tag.into()),
        };
        assert_eq!(
            known_object(&object("\"1\"")),
            known_object(&object("\"1\""))
        );
        assert_ne!(
            known_object(&object("\"1\"")),
            known_object(&object("\"2\""))
        );
    }

    #[test]
    fn a_source_path_that_names_nothing_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = |p: &str| dir.path().join(p).display().to_string();
        std::fs::create_dir(dir.path().join("empty")).unwrap();
        let empty = path("empty");
        assert_eq!(
            expand_globs(&[&empty]).unwrap(),
            [PathBuf::from(&empty)],
            "an empty folder is fine"
        );
        for missing in [path("nope"), path("nope/*.hdf5"), path("empty/*.hdf5")] {
            let err = expand_globs(&[&missing]).unwrap_err().to_string();
            assert!(err.contains(&missing), "{err}");
        }
    }

    #[test]
    fn extensions_match_case_insensitively() {
        assert!(has_extension("demos/a.HDF5", &["hdf5", "h5"]));
        assert!(!has_extension("demos/a.hdf5.tmp", &["hdf5"]));
        assert!(!has_extension("demos/", &["hdf5"]));
    }
}
