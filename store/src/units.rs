//! Sizes and durations as a user writes them (`--memory-limit 4GiB`, `--timeout 5m`):
//! [`ByteSize`], [`parse_duration`] and why either may not parse ([`UnitError`]).

use std::fmt;
use std::str::FromStr;
use std::time::Duration;
use thiserror::Error;

/// Why a size or a duration does not parse, or is out of the accepted range.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum UnitError {
    /// A size (`--memory-limit`) that does not parse.
    #[error("invalid size `{0}` (expected e.g. 4GiB, 512MB, 1048576)")]
    InvalidSize(String),
    /// A size below one byte.
    #[error("invalid size `{0}`: must be at least one byte")]
    SizeTooSmall(String),
    /// A size above [`ByteSize::MAX`].
    #[error("invalid size `{given}`: too large (at most {max})")]
    SizeTooLarge {
        /// What the user passed.
        given: String,
        /// The largest size accepted.
        max: ByteSize,
    },
    /// A duration (`--timeout`) that does not parse.
    #[error("invalid duration `{0}` (expected e.g. 300, 30s, 5m, 1h30m)")]
    InvalidDuration(String),
    /// A duration that is not more than zero.
    #[error("invalid duration `{0}`: must be more than zero")]
    DurationNotPositive(String),
    /// A duration above [`MAX_DURATION_HOURS`].
    #[error("invalid duration `{given}`: too long (at most {max})")]
    DurationTooLong {
        /// What the user passed.
        given: String,
        /// The longest duration accepted, as it would be written (`1000000h`).
        max: String,
    },
}

/// A number of bytes, read as `4GiB`, `512MB`, `2G` or `1048576` and shown as `4 GiB`.
/// `KB`/`MB`/`GB`/`TB` are powers of 1000; `KiB`/`MiB`/`GiB`/`TiB` and the bare
/// `K`/`M`/`G`/`T` powers of 1024.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ByteSize(pub u64);

const BINARY_UNITS: [(&str, u64); 4] = [
    ("TiB", 1 << 40),
    ("GiB", 1 << 30),
    ("MiB", 1 << 20),
    ("KiB", 1 << 10),
];
const DECIMAL_UNITS: [(&str, u64); 4] = [
    ("TB", 1_000_000_000_000),
    ("GB", 1_000_000_000),
    ("MB", 1_000_000),
    ("KB", 1_000),
];

impl ByteSize {
    /// The size in bytes as a `usize` (saturated; sizes are at most [`ByteSize::MAX`]).
    pub fn bytes(self) -> usize {
        usize::try_from(self.0).unwrap_or(usize::MAX)
    }

    /// The largest size accepted: 1 EiB, far beyond any machine's memory or disk,
    /// and exact in every integer type a limit is converted to.
    pub const MAX: ByteSize = ByteSize(1 << 60);
}

impl FromStr for ByteSize {
    type Err = UnitError;
    fn from_str(s: &str) -> Result<Self, UnitError> {
        let bad = || UnitError::InvalidSize(s.to_string());
        let t = s.trim();
        let split = t
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(t.len());
        let (num, unit) = t.split_at(split);
        let num: f64 = num.parse().map_err(|_| bad())?;
        let unit = unit.trim().to_ascii_lowercase();
        let scale: u64 = match unit.as_str() {
            "" | "b" => 1,
            "k" | "kib" => 1 << 10,
            "m" | "mib" => 1 << 20,
            "g" | "gib" => 1 << 30,
            "t" | "tib" => 1 << 40,
            "kb" => 1_000,
            "mb" => 1_000_000,
            "gb" => 1_000_000_000,
            "tb" => 1_000_000_000_000,
            _ => return Err(bad()),
        };
        let bytes = (num * scale as f64).round();
        if bytes > ByteSize::MAX.0 as f64 {
            return Err(UnitError::SizeTooLarge {
                given: s.to_string(),
                max: ByteSize::MAX,
            });
        }
        if bytes < 1.0 {
            return Err(UnitError::SizeTooSmall(s.to_string()));
        }
        Ok(ByteSize(bytes as u64))
    }
}

impl fmt::Display for ByteSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.0;
        // The largest unit that shows `n` exactly with at most one decimal.
        let mut units: Vec<_> = BINARY_UNITS.iter().chain(&DECIMAL_UNITS).collect();
        units.sort_by_key(|(_, u)| std::cmp::Reverse(*u));
        let exact = units
            .iter()
            .find(|(_, u)| n >= *u && (u128::from(n) * 10) % u128::from(*u) == 0);
        let (name, u) = match exact {
            Some((name, u)) => (*name, *u),
            None => match BINARY_UNITS.iter().find(|(_, u)| n >= *u) {
                Some((name, u)) => (*name, *u),
                None => return write!(f, "{n} B"),
            },
        };
        if n.is_multiple_of(u) {
            write!(f, "{} {name}", n / u)
        } else {
            write!(f, "{:.1} {name}", n as f64 / u as f64)
        }
    }
}

/// The longest duration [`parse_duration`] accepts, in hours (over a century).
pub const MAX_DURATION_HOURS: f64 = 1_000_000.0;

/// Reads a duration: plain seconds (`300`, `1.5`) or amounts with units, as in
/// `500ms`, `30s`, `5m`, `1h`, `1m30s`.
pub fn parse_duration(s: &str) -> Result<Duration, UnitError> {
    let bad = || UnitError::InvalidDuration(s.to_string());
    let t = s.trim();
    let mut total = 0.0;
    let mut rest = t;
    let mut first = true;
    while !rest.is_empty() {
        let split = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(rest.len());
        let (num, tail) = rest.split_at(split);
        let num: f64 = num.parse().map_err(|_| bad())?;
        let tail = tail.trim_start();
        let unit_len = tail
            .find(|c: char| !c.is_ascii_alphabetic())
            .unwrap_or(tail.len());
        let (unit, tail) = tail.split_at(unit_len);
        let scale = match unit {
            "" if first && tail.is_empty() => 1.0,
            "ms" => 0.001,
            "s" | "sec" | "secs" => 1.0,
            "m" | "min" | "mins" => 60.0,
            "h" | "hr" | "hrs" => 3600.0,
            _ => return Err(bad()),
        };
        total += num * scale;
        rest = tail.trim_start();
        first = false;
    }
    if total > MAX_DURATION_HOURS * 3600.0 {
        return Err(UnitError::DurationTooLong {
            given: s.to_string(),
            max: format!("{MAX_DURATION_HOURS}h"),
        });
    }
    if total <= 0.0 {
        return Err(UnitError::DurationNotPositive(s.to_string()));
    }
    Ok(Duration::from_secs_f64(total))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn sizes_read_in_decimal_and_binary_units() {
        let b = |s: &str| s.parse::<ByteSize>().map(|b| b.0).ok();
        assert_eq!(b("4GiB"), Some(4 << 30));
        assert_eq!(b("2G"), Some(2 << 30));
        assert_eq!(b("512MB"), Some(512_000_000));
        assert_eq!(b("512 mib"), Some(512 << 20));
        assert_eq!(b("1.5GiB"), Some(3 << 29));
        assert_eq!(b("1048576"), Some(1 << 20));
        for bad in ["", "GiB", "4 parsecs", "0", "-1G"] {
            assert!(b(bad).is_none(), "{bad}");
        }
        let e = |s: &str| s.parse::<ByteSize>().unwrap_err().to_string();
        assert_eq!(
            e("4 parsecs"),
            "invalid size `4 parsecs` (expected e.g. 4GiB, 512MB, 1048576)"
        );
        assert_eq!(e("0"), "invalid size `0`: must be at least one byte");
    }

    #[test]
    fn oversized_sizes_and_durations_are_too_large_not_too_small() {
        let e = "99999999999999999999GiB".parse::<ByteSize>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid size `99999999999999999999GiB`: too large (at most 1048576 TiB)"
        );
        assert_eq!("1048576TiB".parse::<ByteSize>().ok(), Some(ByteSize::MAX));
        assert!("1048577TiB".parse::<ByteSize>().is_err());
        let e = parse_duration("99999999999999h").unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid duration `99999999999999h`: too long (at most 1000000h)"
        );
        assert!(parse_duration("1000000h").is_ok());
        assert!(parse_duration("1000001h").is_err());
    }

    #[test]
    fn sizes_show_in_the_unit_they_are_exact_in() {
        assert_eq!(crate::limits::DEFAULT_MEMORY_LIMIT.to_string(), "4 GiB");
        assert_eq!(ByteSize(512_000_000).to_string(), "512 MB");
        assert_eq!(ByteSize(1536 << 20).to_string(), "1.5 GiB");
        assert_eq!(ByteSize(100).to_string(), "100 B");
        let s = ByteSize(3 << 29);
        assert_eq!(s.to_string().parse::<ByteSize>().ok(), Some(s));
    }

    #[test]
    fn durations_read_as_seconds_or_with_units() {
        let d = |s: &str| parse_duration(s).ok();
        assert_eq!(d("300"), Some(Duration::from_secs(300)));
        assert_eq!(d("30s"), Some(Duration::from_secs(30)));
        assert_eq!(d("5m"), Some(Duration::from_secs(300)));
        assert_eq!(d("1h30m"), Some(Duration::from_secs(5400)));
        assert_eq!(d("1m 30s"), Some(Duration::from_secs(90)));
        assert_eq!(d("500ms"), Some(Duration::from_millis(500)));
        assert_eq!(d("1.5"), Some(Duration::from_millis(1500)));
        for bad in ["", "0", "soon", "5 fortnights", "1m30", "-3s"] {
            assert!(d(bad).is_none(), "{bad}");
        }
        let e = |s: &str| parse_duration(s).unwrap_err().to_string();
        assert_eq!(
            e("soon"),
            "invalid duration `soon` (expected e.g. 300, 30s, 5m, 1h30m)"
        );
        assert_eq!(e("0"), "invalid duration `0`: must be more than zero");
    }
}
