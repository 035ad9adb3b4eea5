//! One shard of a job split N ways (`--shard I/N`), and which work it owns.
//!
//! A shard owns a key (a source's sha256, an episode id) when the first eight bytes
//! of the key's sha256 name it modulo N: deterministic, disjoint, independent of
//! what else is in the store, so a shard rerun alone after a crash picks up exactly
//! the work it had. Work given as an ordered list (simulator tasks) is dealt out by
//! position instead, which balances a short list better than a hash.

use sha2::{Digest, Sha256};
use std::fmt;
use std::str::FromStr;

/// The Kubernetes Indexed Job contract: each pod's completion index.
pub const COMPLETION_INDEX_ENV: &str = "JOB_COMPLETION_INDEX";

/// This process's part of a job split into `count` shards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shard {
    index: u32,
    count: u32,
}

/// Why a shard could not be named.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// Not of the form `I/N` with integers.
    #[error("`{0}` is not a shard: expected I/N, e.g. 0/4")]
    Syntax(String),
    /// N is zero, or I is not below N.
    #[error("shard {index}/{count} does not exist: need N > 0 and 0 <= I < N")]
    OutOfRange {
        /// The shard asked for (I, from 0).
        index: u64,
        /// The number of shards (N).
        count: u64,
    },
    /// `--shards N` without a completion index in the environment.
    #[error("--shards {0} needs {COMPLETION_INDEX_ENV} (set by a Kubernetes Indexed Job), or name the shard with --shard I/{0}")]
    NoIndex(u32),
    /// The completion index is not a number.
    #[error("{COMPLETION_INDEX_ENV}=`{0}` is not a shard index")]
    BadIndex(String),
}

impl Shard {
    /// The whole job, unsplit.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`.
    pub fn new(index: u64, count: u64) -> Result<Shard, ShardError> {
        let out_of_range = || ShardError::OutOfRange { index, count };
        if count == 0 || index >= count {
            return Err(out_of_range());
        }
        Ok(Shard {
            index: u32::try_from(index).map_err(|_| out_of_range())?,
            count: u32::try_from(count).map_err(|_| out_of_range())?,
        })
    }

    /// The shard a CLI names: `--shard I/N` wins; `--shards N` takes I from
    /// `completion_index` (the value of [`COMPLETION_INDEX_ENV`]); neither: the whole job.
    pub fn resolve(
        shard: Option<Shard>,
        shards: Option<u32>,
        completion_index: Option<&str>,
    ) -> Result<Shard, ShardError> {
        match (shard, shards) {
            (Some(s), _) => Ok(s),
            (None, None) => Ok(Shard::WHOLE),
            (None, Some(n)) => {
                let raw = completion_index.ok_or(ShardError::NoIndex(n))?;
                let i = raw
                    .trim()
                    .parse::<u64>()
                    .map_err(|_| ShardError::BadIndex(raw.to_string()))?;
                Shard::new(i, u64::from(n))
            }
        }
    }

    /// This shard's index I.
    pub fn index(&self) -> u32 {
        self.index
    }

    /// The number of shards N.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Whether this is the whole job.
    pub fn is_whole(&self) -> bool {
        self.count == 1
    }

    /// Whether this shard owns the work keyed `key` (a sha256, an episode id).
    pub fn owns(&self, key: &str) -> bool {
        self.is_whole() || shard_of(key, self.count) == self.index
    }

    /// Whether this shard owns the `position`-th item of an ordered list of work.
    pub fn owns_position(&self, position: usize) -> bool {
        position % self.count as usize == self.index as usize
    }
}

/// The shard of `count` that owns `key`.
fn shard_of(key: &str, count: u32) -> u32 {
    let digest = Sha256::digest(key.as_bytes());
    let head = u64::from_be_bytes(digest[..8].try_into().expect("sha256 has 32 bytes"));
    (head % u64::from(count)) as u32
}

impl Default for Shard {
    fn default() -> Shard {
        Shard::WHOLE
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = ShardError;

    fn from_str(s: &str) -> Result<Shard, ShardError> {
        let syntax = || ShardError::Syntax(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(syntax)?;
        let i = i.trim().parse::<u64>().map_err(|_| syntax())?;
        let n = n.trim().parse::<u64>().map_err(|_| syntax())?;
        Shard::new(i, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_and_prints_i_of_n() {
        let s: Shard = "2/3".parse().unwrap();
        assert_eq!((s.index(), s.count()), (2, 3));
        assert_eq!(s.to_string(), "2/3");
        assert!(matches!(
            "3/3".parse::<Shard>(),
            Err(ShardError::OutOfRange { .. })
        ));
        assert!(matches!(
            "0/0".parse::<Shard>(),
            Err(ShardError::OutOfRange { .. })
        ));
        assert!(matches!("1".parse::<Shard>(), Err(ShardError::Syntax(_))));
        assert!(matches!("a/2".parse::<Shard>(), Err(ShardError::Syntax(_))));
        assert!(matches!(
            "-1/2".parse::<Shard>(),
            Err(ShardError::Syntax(_))
        ));
    }

    #[test]
    fn the_completion_index_names_the_shard_only_with_shards() {
        let named = Shard::new(1, 4).unwrap();
        assert_eq!(Shard::resolve(Some(named), Some(8), Some("3")), Ok(named));
        assert_eq!(Shard::resolve(None, None, Some("3")), Ok(Shard::WHOLE));
        assert_eq!(
            Shard::resolve(None, Some(4), Some("3")),
            Ok(Shard::new(3, 4).unwrap())
        );
        assert_eq!(
            Shard::resolve(None, Some(4), None),
            Err(ShardError::NoIndex(4))
        );
        assert!(matches!(
            Shard::resolve(None, Some(4), Some("x")),
            Err(ShardError::BadIndex(_))
        ));
        assert!(matches!(
            Shard::resolve(None, Some(4), Some("4")),
            Err(ShardError::OutOfRange { .. })
        ));
    }

    #[test]
    fn the_whole_job_owns_everything() {
        assert!(Shard::WHOLE.owns("anything"));
        assert!((0..10).all(|i| Shard::WHOLE.owns_position(i)));
    }

    #[test]
    fn a_hundred_episode_ids_spread_over_four_shards() {
        let counts = (0..100).fold([0usize; 4], |mut c, i| {
            let id = crate::EpisodeId::derive(&format!("{i:064x}"), "demo_0");
            let owner = (0..4).find(|&s| Shard::new(s, 4).unwrap().owns(id.as_str()));
            c[owner.unwrap() as usize] += 1;
            c
        });
        assert!(counts.iter().all(|&c| c >= 10), "{counts:?}");
    }

    proptest! {
        #[test]
        fn every_key_belongs_to_exactly_one_shard(key in ".{0,80}", n in 1u64..17) {
            let owners = (0..n).filter(|&i| Shard::new(i, n).unwrap().owns(&key)).count();
            prop_assert_eq!(owners, 1);
        }

        #[test]
        fn every_position_belongs_to_exactly_one_shard(pos in 0usize..10_000, n in 1u64..17) {
            let owners = (0..n).filter(|&i| Shard::new(i, n).unwrap().owns_position(pos)).count();
            prop_assert_eq!(owners, 1);
        }

        #[test]
        fn printing_then_parsing_gives_the_same_shard(n in 1u64..1000, i in 0u64..1000) {
            prop_assume!(i < n);
            let s = Shard::new(i, n).unwrap();
            prop_assert_eq!(s.to_string().parse::<Shard>(), Ok(s));
        }
    }
}
