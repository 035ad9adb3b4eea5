//! Bearer-token authentication of the Flight SQL endpoint.

use crate::error::{FieldError, ServiceError};
use sha2::{Digest, Sha256};
use std::path::Path;
use subtle::ConstantTimeEq;
use tonic::{Request, Status};

/// The token every call must carry as `authorization: Bearer <token>`. Only its
/// SHA-256 is kept, so comparisons take the same time whatever the token's length
/// and wherever a guess first differs.
#[derive(Clone)]
pub struct BearerToken {
    digest: [u8; 32],
}

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BearerToken(<redacted>)")
    }
}

impl BearerToken {
    /// The token in `path`: its first line, surrounding whitespace removed.
    pub fn from_file(path: &Path) -> Result<BearerToken, ServiceError> {
        let text = std::fs::read_to_string(path).map_err(|error| ServiceError::Io {
            what: path.display().to_string(),
            error,
        })?;
        let token = text.lines().next().unwrap_or("").trim();
        if token.is_empty() {
            // A blank first line before the token is refused rather than skipped:
            // every other reader of the file (a proxy, a client script) takes line one.
            let why = if text.trim().is_empty() {
                "the token file is empty"
            } else {
                "the first line is blank; the token must be on the first line"
            };
            return Err(FieldError::new(path.display().to_string(), why).into());
        }
        Ok(BearerToken::new(token))
    }

    /// A token from its text.
    pub fn new(token: &str) -> BearerToken {
        BearerToken {
            digest: Sha256::digest(token.as_bytes()).into(),
        }
    }

    /// Whether `candidate` is the token, compared in constant time.
    pub fn matches(&self, candidate: &str) -> bool {
        let d: [u8; 32] = Sha256::digest(candidate.as_bytes()).into();
        self.digest.ct_eq(&d).into()
    }

    /// Refuses `request` with UNAUTHENTICATED unless its `authorization` header is
    /// `Bearer <this token>`.
    #[allow(clippy::result_large_err)] // tonic's interceptor signature
    pub fn check<T>(&self, request: &Request<T>) -> Result<(), Status> {
        let header = request
            .metadata()
            .get("authorization")
            .ok_or_else(|| Status::unauthenticated("missing `authorization: Bearer …` header"))?;
        let value = header
            .to_str()
            .map_err(|_| Status::unauthenticated("unreadable authorization header"))?;
        let token = bearer_credentials(value)
            .ok_or_else(|| Status::unauthenticated("authorization header is not `Bearer …`"))?;
        if self.matches(token) {
            Ok(())
        } else {
            Err(Status::unauthenticated("wrong bearer token"))
        }
    }
}

/// The credentials of an `authorization` value whose scheme is `Bearer`, in any case
/// (RFC 9110: auth schemes are case-insensitive), surrounding whitespace removed.
fn bearer_credentials(value: &str) -> Option<&str> {
    let (scheme, credentials) = value.trim_start().split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| credentials.trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request_with(header: Option<&str>) -> Request<()> {
        let mut r = Request::new(());
        if let Some(h) = header {
            r.metadata_mut()
                .insert("authorization", h.parse().expect("ascii header"));
        }
        r
    }

    #[test]
    fn accepts_only_the_right_bearer_token() {
        let t = BearerToken::new("s3cret");
        assert!(t.check(&request_with(Some("Bearer s3cret"))).is_ok());
        for bad in [
            None,
            Some("Bearer s3cre"),
            Some("Basic s3cret"),
            Some("s3cret"),
        ] {
            let e = t.check(&request_with(bad)).unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unauthenticated, "{bad:?}");
        }
    }

    #[test]
    fn token_file_takes_its_first_line_and_refuses_an_empty_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("token");
        std::fs::write(&p, "  abc \nignored\n").unwrap();
        assert!(BearerToken::from_file(&p).unwrap().matches("abc"));
        std::fs::write(&p, "\n").unwrap();
        let e = BearerToken::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("token") && e.contains(&p.display().to_string()),
            "{e}"
        );
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        let t = BearerToken::new("s3cret");
        for ok in ["BEARER s3cret", "bearer s3cret", "bEaReR  s3cret "] {
            assert!(t.check(&request_with(Some(ok))).is_ok(), "{ok}");
        }
        for bad in ["Bearers3cret", "Bearer", "BEARER s3cre", "Bear s3cret"] {
            assert!(t.check(&request_with(Some(bad))).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_token_file_with_a_blank_first_line_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("token");
        std::fs::write(&p, "\n  \ns3cret\n").unwrap();
        let e = BearerToken::from_file(&p).unwrap_err().to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
        assert!(
            e.contains("the first line is blank; the token must be on the first line"),
            "{e}"
        );
        std::fs::write(&p, " \n\n").unwrap();
        let e = BearerToken::from_file(&p).unwrap_err().to_string();
        assert!(e.ends_with("the token file is empty"), "{e}");
    }

    #[test]
    fn debug_never_shows_the_token() {
        assert!(!format!("{:?}", BearerToken::new("s3cret")).contains("s3cret"));
    }
}
