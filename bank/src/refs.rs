//! Bank references: `NAME` (its `latest` tag), `NAME@TAG`, `NAME@<id or unique
//! prefix>`. Every consumer resolves a reference to an id once and records the id.

use crate::error::BankError;
use crate::publish::LATEST;
use raid_store::Store;

/// A resolved reference.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resolved {
    /// Bank name.
    pub name: String,
    /// Snapshot id (64 hex).
    pub id: String,
    /// How it resolved: `tag latest`, `id prefix 3f2a`...
    pub via: String,
}

/// Splits `NAME[@SELECTOR]`.
pub fn parse(reference: &str) -> (&str, Option<&str>) {
    match reference.split_once('@') {
        Some((n, s)) => (n, Some(s)),
        None => (reference, None),
    }
}

/// Resolves `reference` to one published snapshot.
pub async fn resolve(store: &Store, reference: &str) -> Result<Resolved, BankError> {
    let err = |reason: String| BankError::Ref {
        reference: reference.to_string(),
        reason,
    };
    let (name, selector) = parse(reference);
    if name.is_empty() || selector.is_some_and(str::is_empty) {
        return Err(err("expected NAME, NAME@TAG or NAME@ID".into()));
    }
    let names = store.bank_names().await?;
    if !names.iter().any(|n| n == name) {
        return Err(err(format!(
            "no bank `{name}` (banks: {})",
            if names.is_empty() {
                "none".into()
            } else {
                names.join(", ")
            }
        )));
    }
    let tag = selector.unwrap_or(LATEST);
    if store.bank_tags(name).await?.iter().any(|t| t == tag) {
        if let Some(h) = store.tag_head(name, tag).await? {
            return Ok(Resolved {
                name: name.into(),
                id: h.bank_id,
                via: format!("tag {tag}"),
            });
        }
    }
    let Some(prefix) = selector else {
        return Err(err(format!("bank `{name}` has no `{LATEST}` tag yet")));
    };
    let ids = store.bank_ids(name).await?;
    let hits: Vec<&String> = ids.iter().filter(|id| id.starts_with(prefix)).collect();
    match hits.as_slice() {
        [one] => Ok(Resolved {
            name: name.into(),
            id: (*one).clone(),
            via: format!("id prefix {prefix}"),
        }),
        [] => Err(err(format!(
            "no tag or snapshot id `{prefix}` in bank `{name}`"
        ))),
        many => Err(err(format!(
            "`{prefix}` matches {} snapshots ({}); give more of the id",
            many.len(),
            many.iter().map(|i| &i[..12]).collect::<Vec<_>>().join(", ")
        ))),
    }
}
