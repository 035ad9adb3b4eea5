//! Index lists as users type them: `0-9`, `0,3,5`, `0-4,7`.

/// Why an index list does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IndicesError {
    /// An item is neither an index nor a range.
    #[error("`{part}` in `{list}` is not an index or a range like 0-9")]
    NotAnIndex {
        /// The item, trimmed.
        part: String,
        /// The whole list as given.
        list: String,
    },
    /// A range whose end is before its start.
    #[error("range `{0}` runs backwards")]
    Backwards(String),
    /// A range of more than 100 000 indices.
    #[error("range `{0}` is too long")]
    TooLong(String),
}

/// Parses a comma-separated list of indices and inclusive ranges, in the order
/// given, without duplicates.
pub fn parse_indices(s: &str) -> Result<Vec<usize>, IndicesError> {
    let mut out: Vec<usize> = Vec::new();
    for part in s.split(',').map(str::trim) {
        let bad = || IndicesError::NotAnIndex {
            part: part.to_string(),
            list: s.to_string(),
        };
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (part, part),
        };
        let a: usize = a.parse().map_err(|_| bad())?;
        let b: usize = b.parse().map_err(|_| bad())?;
        if b < a {
            return Err(IndicesError::Backwards(part.to_string()));
        }
        if b - a > 100_000 {
            return Err(IndicesError::TooLong(part.to_string()));
        }
        for i in a..=b {
            if !out.contains(&i) {
                out.push(i);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lists_and_ranges() {
        assert_eq!(parse_indices("0-3").unwrap(), [0, 1, 2, 3]);
        assert_eq!(parse_indices("5, 1-2,5").unwrap(), [5, 1, 2]);
        assert_eq!(parse_indices("7").unwrap(), [7]);
        for bad in ["", "a", "3-1", "1-", "-1", "1,,2"] {
            assert!(parse_indices(bad).is_err(), "{bad}");
        }
    }

    proptest! {
        #[test]
        fn a_printed_list_parses_back(v in proptest::collection::btree_set(0usize..1000, 1..30)) {
            let text = v.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",");
            let back = parse_indices(&text).unwrap();
            prop_assert_eq!(back, v.into_iter().collect::<Vec<_>>());
        }
    }
}
