//! The rebuild lease: an append-only history of records under
//! `leases/<name>/<seq>.json`, each written put-if-absent. The newest record says
//! who holds the lease and until when. Taking it, renewing it and releasing it each
//! append the next record, so two processes racing for it contend for the same
//! object name and exactly one wins, on a local folder and on S3 alike (object
//! stores offer create-if-absent everywhere, compare-and-swap on an existing
//! object not everywhere). A holder that crashes stops renewing; once its
//! record's expiry passes, the next rebuild takes the lease over.

use chrono::{DateTime, Duration, SecondsFormat, Utc};
use raid_schemas::layout::{lease_dir, lease_record_path};
use raid_schemas::LeaseRecord;
use raid_store::{Store, StoreError};

/// Why a lease could not be taken or kept.
#[derive(Debug, thiserror::Error)]
pub enum LeaseError {
    /// Someone else holds it and it has not expired.
    #[error("lease `{name}` is held by {owner} until {expires_at}; another rebuild is running (it is taken over once it expires)")]
    Held {
        /// Lease name.
        name: String,
        /// The holder.
        owner: String,
        /// Its expiry.
        expires_at: String,
    },
    /// Our lease expired and someone else took it over: stop writing.
    #[error("lease `{name}` was taken over by {owner} (ours had expired); this rebuild stops")]
    Lost {
        /// Lease name.
        name: String,
        /// The new holder.
        owner: String,
    },
    /// A record in the history is unreadable.
    #[error("lease `{name}`: {message}")]
    Corrupt {
        /// Lease name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// The ttl puts the lease's expiry past what the clock can hold.
    #[error("lease `{name}`: a ttl of {seconds} s from {at} is out of range")]
    TtlOutOfRange {
        /// Lease name.
        name: String,
        /// The ttl asked for.
        seconds: i64,
        /// When it would have started.
        at: String,
    },
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// A held lease.
#[derive(Debug)]
pub struct Lease {
    store: Store,
    name: String,
    owner: String,
    ttl: Duration,
    seq: u64,
    expires_at: DateTime<Utc>,
}

/// An owner name for this process: `host:pid:nonce`.
pub fn default_owner() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_else(|_| "host".into());
    format!(
        "{host}:{}:{:08x}",
        std::process::id(),
        rand::random::<u32>()
    )
}

fn stamp(t: DateTime<Utc>) -> String {
    t.to_rfc3339_opts(SecondsFormat::Millis, true)
}

/// The newest record of lease `name`, if any.
pub async fn head(store: &Store, name: &str) -> Result<Option<LeaseRecord>, LeaseError> {
    let names = store.list_objects(&lease_dir(name)).await?;
    let Some(newest) = names.iter().filter(|n| n.ends_with(".json")).max() else {
        return Ok(None);
    };
    let path = format!("{}/{newest}", lease_dir(name));
    let corrupt = |message: String| LeaseError::Corrupt {
        name: name.to_string(),
        message,
    };
    let bytes = store
        .get_object(&path)
        .await?
        .ok_or_else(|| corrupt(format!("{path} vanished")))?;
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| corrupt(format!("{path}: {e}")))
}

/// When a lease `name` taken or renewed at `now` for `ttl` expires.
fn expiry(name: &str, now: DateTime<Utc>, ttl: Duration) -> Result<DateTime<Utc>, LeaseError> {
    now.checked_add_signed(ttl)
        .ok_or_else(|| LeaseError::TtlOutOfRange {
            name: name.to_string(),
            seconds: ttl.num_seconds(),
            at: stamp(now),
        })
}

/// Whether `rec` still holds the lease at `now`.
fn holds(rec: &LeaseRecord, now: DateTime<Utc>) -> bool {
    !rec.released
        && DateTime::parse_from_rfc3339(&rec.expires_at)
            .map(|t| t.with_timezone(&Utc) > now)
            .unwrap_or(false)
}

impl Lease {
    /// Takes lease `name` for `owner` for `ttl`, as of `now`: when nobody holds it,
    /// it was released, or its holder's record has expired.
    pub async fn acquire(
        store: &Store,
        name: &str,
        owner: &str,
        ttl: Duration,
        now: DateTime<Utc>,
    ) -> Result<Lease, LeaseError> {
        loop {
            let current = head(store, name).await?;
            if let Some(rec) = &current {
                if holds(rec, now) && rec.owner != owner {
                    return Err(LeaseError::Held {
                        name: name.to_string(),
                        owner: rec.owner.clone(),
                        expires_at: rec.expires_at.clone(),
                    });
                }
            }
            let seq = current.map_or(1, |r| r.seq + 1);
            let lease = Lease {
                store: store.clone(),
                name: name.to_string(),
                owner: owner.to_string(),
                ttl,
                seq,
                expires_at: expiry(name, now, ttl)?,
            };
            if lease.append(now, false).await? {
                return Ok(lease);
            }
            // Another process appended `seq` first: look again at who holds it.
        }
    }

    /// Waits up to `wait` for the lease, trying again every 5 s at most; the last
    /// refusal is the error. The clock is `now()`, so tests need not wait for real time.
    pub async fn acquire_waiting(
        store: &Store,
        name: &str,
        owner: &str,
        ttl: Duration,
        wait: std::time::Duration,
        now: impl Fn() -> DateTime<Utc>,
    ) -> Result<Lease, LeaseError> {
        let started = std::time::Instant::now();
        loop {
            match Lease::acquire(store, name, owner, ttl, now()).await {
                Err(LeaseError::Held { .. }) if started.elapsed() < wait => {
                    let left = wait.saturating_sub(started.elapsed());
                    tokio::time::sleep(left.min(std::time::Duration::from_secs(5))).await;
                }
                other => return other,
            }
        }
    }

    /// Writes record `self.seq`; false when another process wrote it first.
    async fn append(&self, now: DateTime<Utc>, released: bool) -> Result<bool, LeaseError> {
        let rec = LeaseRecord {
            seq: self.seq,
            owner: self.owner.clone(),
            at: stamp(now),
            expires_at: stamp(if released { now } else { self.expires_at }),
            released,
        };
        let bytes = serde_json::to_vec_pretty(&rec).expect("a lease record serialises");
        Ok(self
            .store
            .put_if_absent(&lease_record_path(&self.name, self.seq), bytes)
            .await?)
    }

    /// Extends the lease by its ttl from `now`. Fails with [`LeaseError::Lost`]
    /// when someone else appended after our last record (ours had expired).
    pub async fn renew(&mut self, now: DateTime<Utc>) -> Result<(), LeaseError> {
        self.expires_at = expiry(&self.name, now, self.ttl)?;
        self.seq += 1;
        if self.append(now, false).await? {
            return Ok(());
        }
        let owner = head(&self.store, &self.name)
            .await?
            .map_or_else(|| "?".to_string(), |r| r.owner);
        Err(LeaseError::Lost {
            name: self.name.clone(),
            owner,
        })
    }

    /// Releases the lease, so the next rebuild need not wait for the expiry.
    pub async fn release(mut self, now: DateTime<Utc>) -> Result<(), LeaseError> {
        self.seq += 1;
        self.append(now, true).await?;
        Ok(())
    }

    /// Who holds it.
    pub fn owner(&self) -> &str {
        &self.owner
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: &str) -> DateTime<Utc> {
        DateTime::parse_from_rfc3339(s).unwrap().with_timezone(&Utc)
    }

    #[tokio::test]
    async fn a_held_lease_refuses_others_until_it_expires_or_is_released() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let ttl = Duration::seconds(60);
        let t0 = at("2026-12-16T03:00:00Z");
        let mut a = Lease::acquire(&store, "rebuild", "a", ttl, t0)
            .await
            .unwrap();
        let err = Lease::acquire(&store, "rebuild", "b", ttl, t0 + Duration::seconds(30))
            .await
            .unwrap_err();
        assert!(
            matches!(&err, LeaseError::Held { owner, .. } if owner == "a"),
            "{err}"
        );
        assert!(err
            .to_string()
            .contains("held by a until 2026-12-16T03:01:00"));
        // Renewed at +50 s, it holds until +110 s.
        a.renew(t0 + Duration::seconds(50)).await.unwrap();
        assert!(
            Lease::acquire(&store, "rebuild", "b", ttl, t0 + Duration::seconds(100))
                .await
                .is_err()
        );
        // Released: taken at once.
        a.release(t0 + Duration::seconds(101)).await.unwrap();
        let b = Lease::acquire(&store, "rebuild", "b", ttl, t0 + Duration::seconds(102))
            .await
            .unwrap();
        assert_eq!(b.owner(), "b");
        assert_eq!(head(&store, "rebuild").await.unwrap().unwrap().seq, 4);
    }

    #[tokio::test]
    async fn a_stale_lease_is_taken_over_and_its_holder_learns_it_lost() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let ttl = Duration::seconds(60);
        let t0 = at("2026-12-16T03:00:00Z");
        let mut crashed = Lease::acquire(&store, "rebuild", "a", ttl, t0)
            .await
            .unwrap();
        let late = t0 + Duration::seconds(61);
        let b = Lease::acquire(&store, "rebuild", "b", ttl, late)
            .await
            .unwrap();
        assert_eq!(b.owner(), "b");
        let err = crashed.renew(late).await.unwrap_err();
        assert!(
            matches!(&err, LeaseError::Lost { owner, .. } if owner == "b"),
            "{err}"
        );
    }

    #[tokio::test]
    async fn a_ttl_past_the_end_of_time_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let ttl = Duration::seconds(100_000_000_000_000);
        let err = Lease::acquire(&store, "rebuild", "a", ttl, Utc::now())
            .await
            .unwrap_err();
        assert!(matches!(err, LeaseError::TtlOutOfRange { .. }), "{err}");
        assert!(
            head(&store, "rebuild").await.unwrap().is_none(),
            "nothing written"
        );
    }

    #[tokio::test]
    async fn racing_acquirers_get_one_lease() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let t0 = at("2026-12-16T03:00:00Z");
        let tries = (0..8).map(|i| {
            let store = store.clone();
            tokio::spawn(async move {
                Lease::acquire(
                    &store,
                    "rebuild",
                    &format!("p{i}"),
                    Duration::seconds(60),
                    t0,
                )
                .await
                .is_ok()
            })
        });
        let mut won = 0;
        for t in tries {
            won += usize::from(t.await.unwrap());
        }
        assert_eq!(won, 1);
    }
}
