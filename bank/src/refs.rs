//! Bank references: `NAME` (its `latest` tag), `NAME@TAG`, `NAME@<id or unique
//! prefix>`. Every consumer resolves a reference to an id once and records the id.

use crate::error::{BankError, PrefixError};
use crate::publish::LATEST;
use raid_schemas::ids::looks_like_id;
use raid_schemas::short_id;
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
    // A selector that reads as an id is an id first: a tag can never shadow it.
    if let Some(prefix) = selector.filter(|s| looks_like_id(s)) {
        let ids = store.bank_ids(name).await?;
        if let Ok(id) = match_prefix(&ids, prefix) {
            return Ok(Resolved {
                name: name.into(),
                id,
                via: format!("id prefix {prefix}"),
            });
        }
    }
    let tag = selector.unwrap_or(LATEST);
    if store.bank_tags(name).await?.iter().any(|t| t == tag) {
        if let Some(h) = store.tag_head(name, tag).await? {
            return Ok(Resolved {
                name: name.into(),
                id: h.bank_id.as_str().to_string(),
                via: format!("tag {tag}"),
            });
        }
    }
    let Some(prefix) = selector else {
        return Err(err(format!("bank `{name}` has no `{LATEST}` tag yet")));
    };
    let ids = store.bank_ids(name).await?;
    let id = match_prefix(&ids, prefix).map_err(|error| BankError::Prefix {
        reference: reference.to_string(),
        name: name.to_string(),
        error: Box::new(error),
    })?;
    Ok(Resolved {
        name: name.into(),
        id,
        via: format!("id prefix {prefix}"),
    })
}

/// The one id in `ids` starting with `prefix`.
pub fn match_prefix(ids: &[String], prefix: &str) -> Result<String, PrefixError> {
    let hits: Vec<&String> = ids.iter().filter(|id| id.starts_with(prefix)).collect();
    match hits.as_slice() {
        [one] => Ok((*one).clone()),
        [] => Err(PrefixError::NoMatch(prefix.to_string())),
        many => Err(PrefixError::Ambiguous {
            prefix: prefix.to_string(),
            matches: many.iter().map(|i| short_id(i).to_string()).collect(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_must_be_unique() {
        let ids = vec!["ab12".to_string(), "ab34".to_string(), "cd56".to_string()];
        assert_eq!(match_prefix(&ids, "ab3").unwrap(), "ab34");
        assert_eq!(match_prefix(&ids, "cd56").unwrap(), "cd56");
        assert!(match_prefix(&ids, "ab")
            .unwrap_err()
            .to_string()
            .contains("matches 2 snapshots (ab12, ab34)"));
        assert!(match_prefix(&ids, "ff")
            .unwrap_err()
            .to_string()
            .contains("no tag or snapshot id `ff`"));
        assert_eq!(parse("b@latest"), ("b", Some("latest")));
        assert_eq!(parse("b"), ("b", None));
    }
}
