//! Value parsers shared by the commands' flags: a name that may not be empty, a
//! count that may not be zero. clap reports a refusal with the flag's name.

/// A dataset (or other) name: any text but the empty one.
pub fn name(s: &str) -> Result<String, String> {
    match s.trim().is_empty() {
        true => Err("a name cannot be empty".into()),
        false => Ok(s.to_string()),
    }
}

/// A count of 1 or more (steps, episodes).
pub fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be 1 or more".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_names_and_zero_counts_are_refused() {
        assert!(name("").is_err() && name("  ").is_err());
        assert_eq!(name("scripted").unwrap(), "scripted");
        assert!(positive("0").is_err() && positive("x").is_err());
        assert_eq!(positive("220").unwrap(), 220);
    }
}
