//! A snapshot's manifest as a person reads it (`bank show`).

use raid_schemas::{short_id, BankManifest};
use std::fmt;

/// The summary `bank show` prints of a manifest (see [`describe`]).
#[derive(Debug, Clone, Copy)]
pub struct Description<'a> {
    manifest: &'a BankManifest,
    via: &'a str,
}

/// The summary of `manifest` that `bank show` prints, one line per item (selection,
/// splits, payload, versions read, action statistics); `via` says how its
/// reference resolved (`tag latest`, `id prefix 3f2a`...).
pub fn describe<'a>(manifest: &'a BankManifest, via: &'a str) -> Description<'a> {
    Description { manifest, via }
}

impl fmt::Display for Description<'_> {
    fn fmt(&self, out: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (m, via) = (self.manifest, self.via);
        writeln!(out, "bank {} snapshot {} ({via})", m.name, m.id)?;
        writeln!(out, "protocol: {}", m.protocol.label())?;
        writeln!(
            out,
            "created {} by raidstore {}",
            m.lineage.created_at, m.lineage.raidstore_version
        )?;
        let s = &m.selection;
        writeln!(
            out,
            "selection: dataset {}, tasks {}, {}, val fraction {}, seed {}, alignment {}",
            s.dataset,
            s.tasks.as_ref().map_or("all".into(), |t| format!("{t:?}")),
            match (s.demos_per_task, s.demos) {
                (Some(k), _) => format!("{k} demos per task"),
                (None, Some(n)) => format!("{n} demos"),
                _ => "all demos".into(),
            },
            s.val_fraction,
            s.seed,
            m.alignment
        )?;
        writeln!(
            out,
            "encoder: {} ({}), feature dim {}, key dim {}",
            m.encoder_id, s.camera, m.payload.feat_dim, m.payload.key_dim
        )?;
        let c = &m.counts;
        writeln!(
            out,
            "episodes: {} train, {} val; transitions: {} train, {} val; served: {}",
            c.train_episodes, c.val_episodes, c.train_transitions, c.val_transitions, c.served
        )?;
        writeln!(
            out,
            "payload: {} ({} bytes, sha256 {})",
            m.payload.file, m.payload.bytes, m.payload.sha256
        )?;
        for s in &m.payload.segments {
            writeln!(
                out,
                "  segment {}: {} episodes, {} transitions, {} bytes",
                short_id(&s.sha256),
                s.episodes.len(),
                s.rows(),
                s.bytes
            )?;
        }
        let t: Vec<String> = m
            .lineage
            .tables
            .iter()
            .map(|(k, v)| format!("{k}@{}", v.map_or("-".into(), |v| v.to_string())))
            .collect();
        writeln!(out, "read: {}", t.join(", "))?;
        writeln!(
            out,
            "action statistics from {} ({} episodes; std floored at {}):",
            m.action_stats.from, m.action_stats.episodes, m.action_stats.std_floor
        )?;
        for (d, n) in m.action_stats.dims.iter().enumerate() {
            writeln!(
                out,
                "  dim {d}: mean {:>9.5} std {:>8.5} (used {:>8.5}) min {:>8.4} max {:>8.4}",
                n.mean, n.std, n.std_used, n.min, n.max
            )?;
        }
        Ok(())
    }
}
