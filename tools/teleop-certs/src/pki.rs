//! A test certificate authority and the leaf certificates it signs, built with `rcgen`
//! (ECDSA P-256 keys, PKCS#8 PEM, which zenoh's QUIC link reads).
//!
//! Also usable from other crates' tests, e.g. for hostile peers:
//!
//! ```
//! use teleop_certs::{CertificateAuthority, LeafSpec, Validity};
//! let dir = tempfile::tempdir().unwrap();
//! // A CA nobody trusts, and a certificate from it with the master's name.
//! let rogue = CertificateAuthority::generate("rogue-ca", Validity::days_from_now(1)).unwrap();
//! let leaf = rogue
//!     .issue(&LeafSpec::new("teleop-default-master", Validity::days_from_now(1)))
//!     .unwrap();
//! let (cert, key) = leaf.write(dir.path(), "rogue-master", false).unwrap();
//! assert!(cert.ends_with("rogue-master.pem") && key.ends_with("rogue-master-key.pem"));
//! // An expired certificate, signed by the same CA.
//! let old = rogue
//!     .issue(&LeafSpec::new("teleop-default-master", Validity::expired_days_ago(2)))
//!     .unwrap();
//! assert!(old.cert_pem().starts_with("-----BEGIN CERTIFICATE-----"));
//! ```

use std::net::IpAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose, SanType,
};

use crate::Error;
use crate::files::{PRIVATE_KEY_MODE, PUBLIC_FILE_MODE, write_file};

const DAY: Duration = Duration::from_secs(86_400);

/// When a certificate is valid: from `not_before` to `not_after` (UTC, whole seconds).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Validity {
    /// Start of the validity.
    pub not_before: SystemTime,
    /// End of the validity.
    pub not_after: SystemTime,
}

impl Validity {
    /// How far before "now" a new certificate's validity starts: the clocks of the hosts of a
    /// rig need not agree (`docs/two-host.md`), and a host whose clock is behind the
    /// generating one must not see a certificate that is "not yet valid".
    pub const BACKDATE: Duration = DAY;

    /// Valid from [`Self::BACKDATE`] ago until `days` days from now.
    ///
    /// ```
    /// let v = teleop_certs::Validity::days_from_now(365);
    /// assert!(v.not_before < std::time::SystemTime::now() && v.not_after > v.not_before);
    /// ```
    #[must_use]
    pub fn days_from_now(days: u32) -> Self {
        let now = SystemTime::now();
        Self {
            not_before: now - Self::BACKDATE,
            not_after: now + DAY * days,
        }
    }

    /// Expired: it ended `days_ago` days ago (`0`: now) after having been valid for 30 days.
    ///
    /// ```
    /// let v = teleop_certs::Validity::expired_days_ago(2);
    /// assert!(v.not_after < std::time::SystemTime::now());
    /// ```
    #[must_use]
    pub fn expired_days_ago(days_ago: u32) -> Self {
        let not_after = SystemTime::now() - DAY * days_ago;
        Self {
            not_before: not_after - DAY * 30,
            not_after,
        }
    }

    fn apply(self, params: &mut CertificateParams) -> Result<(), Error> {
        if self.not_after <= self.not_before {
            return Err(Error::Validity {
                why: "not_after must be later than not_before".into(),
            });
        }
        params.not_before = offset(self.not_before)?;
        params.not_after = offset(self.not_after)?;
        Ok(())
    }
}

/// `t` in whole seconds, if X.509 can say it (years 1..9999; `time`'s own conversion from
/// `SystemTime` panics outside its range).
fn offset(t: SystemTime) -> Result<time::OffsetDateTime, Error> {
    let secs = match t.duration_since(SystemTime::UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_secs()).ok(),
        Err(before) => i64::try_from(before.duration().as_secs()).ok().map(|s| -s),
    };
    secs.and_then(|s| time::OffsetDateTime::from_unix_timestamp(s).ok())
        .filter(|t| (1..=9999).contains(&t.year()))
        .ok_or_else(|| Error::Validity {
            why: "a certificate's validity must lie within the years 1 to 9999".into(),
        })
}

/// A certificate authority: its certificate and the key that signs.
pub struct CertificateAuthority {
    issuer: Issuer<'static, KeyPair>,
    cert_pem: String,
}

impl std::fmt::Debug for CertificateAuthority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the key.
        f.debug_struct("CertificateAuthority")
            .field("cert_pem", &self.cert_pem)
            .finish_non_exhaustive()
    }
}

impl CertificateAuthority {
    /// A new self-signed CA with `common_name`, allowed to sign leaf certificates only (path
    /// length 0).
    pub fn generate(common_name: &str, validity: Validity) -> Result<Self, Error> {
        let what = || format!("the CA {common_name:?}");
        let mut params = CertificateParams::default();
        params.distinguished_name = name(common_name);
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        validity.apply(&mut params)?;
        let key = KeyPair::generate().map_err(Error::generate(what()))?;
        let cert = params.self_signed(&key).map_err(Error::generate(what()))?;
        Ok(Self {
            issuer: Issuer::new(params, key),
            cert_pem: cert.pem(),
        })
    }

    /// Loads a CA written by [`Self::write`] (or `teleop-certs init`: `ca.pem`, `ca-key.pem`).
    pub fn load(cert_pem: &Path, key_pem: &Path) -> Result<Self, Error> {
        let cert = std::fs::read_to_string(cert_pem).map_err(Error::io("reading", cert_pem))?;
        let key = std::fs::read_to_string(key_pem).map_err(Error::io("reading", key_pem))?;
        let key = KeyPair::from_pem(&key)
            .map_err(Error::generate(format!("the key of {}", key_pem.display())))?;
        let issuer = Issuer::from_ca_cert_pem(&cert, key)
            .map_err(Error::generate(format!("the CA of {}", cert_pem.display())))?;
        Ok(Self {
            issuer,
            cert_pem: cert,
        })
    }

    /// The CA's certificate, PEM.
    #[must_use]
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// The CA's private key, PEM (PKCS#8).
    #[must_use]
    pub fn key_pem(&self) -> String {
        self.issuer.key().serialize_pem()
    }

    /// A certificate for `spec` signed by this CA, usable both as a TLS server and a TLS
    /// client (zenoh peers may listen and connect).
    pub fn issue(&self, spec: &LeafSpec) -> Result<IssuedCert, Error> {
        let what = || format!("the certificate {:?}", spec.common_name);
        let mut params = CertificateParams::default();
        params.distinguished_name = name(&spec.common_name);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        params.use_authority_key_identifier_extension = true;
        params.subject_alt_names = spec
            .subject_alt_names
            .iter()
            .map(|s| san(s))
            .collect::<Result<_, _>>()?;
        spec.validity.apply(&mut params)?;
        let key = KeyPair::generate().map_err(Error::generate(what()))?;
        let cert = params
            .signed_by(&key, &self.issuer)
            .map_err(Error::generate(what()))?;
        Ok(IssuedCert {
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }

    /// Writes `DIR/<stem>.pem` and `DIR/<stem>-key.pem` (mode 0600); see
    /// [`IssuedCert::write`].
    pub fn write(
        &self,
        dir: &Path,
        stem: &str,
        overwrite: bool,
    ) -> Result<(PathBuf, PathBuf), Error> {
        write_pair(dir, stem, &self.cert_pem, &self.key_pem(), overwrite)
    }
}

/// What a leaf certificate says: its common name, the names it is valid for and when.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LeafSpec {
    /// Subject common name (the ACL recognises peers by it).
    pub common_name: String,
    /// DNS names and IP addresses (`verify_name_on_connect` checks the one dialled).
    pub subject_alt_names: Vec<String>,
    /// Validity.
    pub validity: Validity,
}

impl LeafSpec {
    /// `common_name` for `localhost` and `127.0.0.1`, valid as `validity` says.
    #[must_use]
    pub fn new(common_name: impl Into<String>, validity: Validity) -> Self {
        Self {
            common_name: common_name.into(),
            subject_alt_names: DEFAULT_SANS.iter().map(|s| (*s).to_owned()).collect(),
            validity,
        }
    }
}

/// The subject alternative names used when none are given.
pub const DEFAULT_SANS: &[&str] = &["localhost", "127.0.0.1"];

/// A signed certificate and its private key, PEM.
pub struct IssuedCert {
    cert_pem: String,
    key_pem: String,
}

impl std::fmt::Debug for IssuedCert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IssuedCert")
            .field("cert_pem", &self.cert_pem)
            .finish_non_exhaustive()
    }
}

impl IssuedCert {
    /// The certificate, PEM.
    #[must_use]
    pub fn cert_pem(&self) -> &str {
        &self.cert_pem
    }

    /// The private key, PEM (PKCS#8).
    #[must_use]
    pub fn key_pem(&self) -> &str {
        &self.key_pem
    }

    /// Writes `DIR/<stem>.pem` (mode 0644) and `DIR/<stem>-key.pem` (mode 0600) and returns
    /// their paths. Without `overwrite`, an existing file is an [`Error::Exists`].
    pub fn write(
        &self,
        dir: &Path,
        stem: &str,
        overwrite: bool,
    ) -> Result<(PathBuf, PathBuf), Error> {
        write_pair(dir, stem, &self.cert_pem, &self.key_pem, overwrite)
    }
}

fn write_pair(
    dir: &Path,
    stem: &str,
    cert: &str,
    key: &str,
    overwrite: bool,
) -> Result<(PathBuf, PathBuf), Error> {
    let (cert_path, key_path) = (
        dir.join(format!("{stem}.pem")),
        dir.join(format!("{stem}-key.pem")),
    );
    if !overwrite {
        for p in [&cert_path, &key_path] {
            if p.exists() {
                return Err(Error::Exists {
                    path: p.clone(),
                    more: 0,
                });
            }
        }
    }
    write_file(&key_path, key.as_bytes(), PRIVATE_KEY_MODE, overwrite)?;
    write_file(&cert_path, cert.as_bytes(), PUBLIC_FILE_MODE, overwrite)?;
    Ok((cert_path, key_path))
}

fn name(common_name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, common_name);
    dn
}

/// A subject alternative name: an IP address, or a DNS name (letters, digits, `-`, `.`, and
/// a leading `*.` wildcard).
pub(crate) fn san(name: &str) -> Result<SanType, Error> {
    let bad = |why: &str| Error::SubjectAltName {
        name: name.to_owned(),
        why: why.to_owned(),
    };
    if let Ok(ip) = name.parse::<IpAddr>() {
        return Ok(SanType::IpAddress(ip));
    }
    let labels = name.strip_prefix("*.").unwrap_or(name);
    let label_ok = |l: &str| {
        !l.is_empty()
            && l.len() <= 63
            && !l.starts_with('-')
            && !l.ends_with('-')
            && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
    };
    if name.len() > 253 || !labels.split('.').all(label_ok) {
        return Err(bad(
            "not an IP address nor a DNS name (letters, digits, '-' and '.', e.g. slave-host or 10.0.0.2)",
        ));
    }
    let dns = name
        .to_owned()
        .try_into()
        .map_err(|_| bad("not an ASCII DNS name"))?;
    Ok(SanType::DnsName(dns))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_are_and_are_not_subject_alt_names() {
        for ok in ["localhost", "127.0.0.1", "::1", "slave-host.lab", "*.lab"] {
            assert!(san(ok).is_ok(), "{ok}");
        }
        for bad in ["", "a b", "-x", "x..y", "é.lab", "quic/127.0.0.1:7447"] {
            assert!(
                matches!(san(bad), Err(Error::SubjectAltName { .. })),
                "{bad}"
            );
        }
    }

    #[test]
    fn a_validity_past_the_year_9999_is_an_error_not_a_panic() {
        let v = Validity::days_from_now(u32::MAX);
        let e = CertificateAuthority::generate("x", v).expect_err("too far");
        assert!(matches!(e, Error::Validity { .. }), "{e}");
    }

    #[test]
    fn an_empty_validity_is_refused() {
        let v = Validity {
            not_before: SystemTime::now(),
            not_after: SystemTime::now() - DAY,
        };
        let e = CertificateAuthority::generate("x", v).expect_err("empty validity");
        assert!(matches!(e, Error::Validity { .. }));
    }
}
