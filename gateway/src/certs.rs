//! Certificates for the encrypted link: a run's own certificate authority, the learner
//! host's certificate (its names as the actor hosts reach it) and the joining hosts'
//! certificates, all signed by that authority, written as PEM files (private keys 0600).
//! Both ends of a QUIC link present one and accept only the run authority's (mutual TLS
//! 1.3, Zenoh's `transport/link/tls/*`).

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What went wrong making or reading certificates.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    /// rcgen refused the parameters (a name that is no DNS name or IP address).
    #[error("cannot make the certificate {what}: {reason}")]
    Make {
        /// Which certificate.
        what: String,
        /// rcgen's error.
        reason: String,
    },
    /// A file could not be written or read.
    #[error("{}: {reason}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        reason: String,
    },
    /// A private key that others may read.
    #[error(
        "{} is readable by others (mode {mode:o}): a private key must be private to its owner; chmod 600 {}",
        path.display(),
        path.display()
    )]
    Exposed {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
}

/// A certificate and its private key, as PEM files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// The certificate.
    pub cert: PathBuf,
    /// Its private key (0600).
    pub key: PathBuf,
}

/// The files a side of the link needs: the run authority's certificate and its own
/// identity.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Credentials {
    /// The run authority's certificate (what the other side's must chain to).
    pub ca: PathBuf,
    /// This side's certificate and key.
    pub identity: Identity,
}

impl Credentials {
    /// The learner host's credentials in a directory [`make_run`] wrote: `ca.pem`,
    /// `learner.pem`, `learner.key`; checked.
    pub fn learner_in(dir: &Path) -> Result<Self, CertError> {
        Self::of(dir, "learner")
    }

    /// A joining host's credentials in a directory [`make_run`] wrote (or its copy on the
    /// actor host): `ca.pem`, `join.pem`, `join.key`; checked.
    pub fn join_in(dir: &Path) -> Result<Self, CertError> {
        Self::of(dir, "join")
    }

    fn of(dir: &Path, stem: &str) -> Result<Self, CertError> {
        let c = Self {
            ca: dir.join("ca.pem"),
            identity: Identity {
                cert: dir.join(format!("{stem}.pem")),
                key: dir.join(format!("{stem}.key")),
            },
        };
        c.check()?;
        Ok(c)
    }

    /// Checks that the files exist and that the private key is private to its owner.
    pub fn check(&self) -> Result<(), CertError> {
        for path in [&self.ca, &self.identity.cert] {
            std::fs::metadata(path).map_err(|e| io(path, &e))?;
        }
        check_private(&self.identity.key)
    }
}

fn io(path: &Path, e: &dyn std::fmt::Display) -> CertError {
    CertError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// Refuses a key file that its group or others may read or write.
pub fn check_private(path: &Path) -> Result<(), CertError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path)
        .map_err(|e| io(path, &e))?
        .permissions()
        .mode();
    if mode & 0o077 != 0 {
        return Err(CertError::Exposed {
            path: path.to_path_buf(),
            mode: mode & 0o777,
        });
    }
    Ok(())
}

/// Days a host certificate is valid for (about two years; the authority ten times that).
pub const VALID_DAYS: i64 = 730;

/// Days since 1970-01-01, UTC.
fn today() -> i64 {
    let s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    (s / 86_400) as i64
}

/// The calendar date (year, month, day) of the day `days` after 1970-01-01 (H. Hinnant's
/// `civil_from_days`).
fn civil(days: i64) -> (i32, u8, u8) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let y = (yoe + era * 400 + i64::from(m <= 2)) as i32;
    (y, m, d)
}

fn make_err(what: &str) -> impl Fn(rcgen::Error) -> CertError + '_ {
    move |e| CertError::Make {
        what: what.to_owned(),
        reason: e.to_string(),
    }
}

/// A run's certificate authority: it signs the learner host's and the joining hosts'
/// certificates, and each side accepts only certificates it signed.
pub struct Authority {
    issuer: Issuer<'static, KeyPair>,
    cert_pem: String,
    key_pem: String,
}

impl Authority {
    /// A new authority named after `run` (a name for people, in its subject).
    pub fn new(run: &str) -> Result<Self, CertError> {
        let what = "of the run authority";
        let mut p = CertificateParams::new(Vec::<String>::new()).map_err(make_err(what))?;
        p.distinguished_name = DistinguishedName::new();
        p.distinguished_name
            .push(DnType::CommonName, format!("armrl {run} authority"));
        // It signs host certificates only, no other authority.
        p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        p.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let (y, m, d) = civil(today() - 1);
        p.not_before = rcgen::date_time_ymd(y, m, d);
        let (y, m, d) = civil(today() + 10 * VALID_DAYS);
        p.not_after = rcgen::date_time_ymd(y, m, d);
        let key = KeyPair::generate().map_err(make_err(what))?;
        let cert = p.self_signed(&key).map_err(make_err(what))?;
        Ok(Self {
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
            issuer: Issuer::new(p, key),
        })
    }

    /// A certificate signed by this authority for a host called `name` (its subject, and
    /// the name the other side is told), valid for the DNS names and IP addresses `names`
    /// (a server's: what the actor hosts connect to) and for serving (`server`) or joining,
    /// from yesterday for [`VALID_DAYS`].
    pub fn sign(
        &self,
        name: &str,
        names: &[String],
        server: bool,
    ) -> Result<(String, String), CertError> {
        self.sign_for(name, names, server, (-1, VALID_DAYS))
    }

    /// [`Self::sign`], valid from the first to the last of `days` (days from today, UTC;
    /// negative: before it).
    pub fn sign_for(
        &self,
        name: &str,
        names: &[String],
        server: bool,
        days: (i64, i64),
    ) -> Result<(String, String), CertError> {
        let what = format!("of {name}");
        let mut p = CertificateParams::new(names.to_vec()).map_err(make_err(&what))?;
        let (y, m, d) = civil(today() + days.0);
        p.not_before = rcgen::date_time_ymd(y, m, d);
        let (y, m, d) = civil(today() + days.1);
        p.not_after = rcgen::date_time_ymd(y, m, d);
        p.distinguished_name = DistinguishedName::new();
        p.distinguished_name.push(DnType::CommonName, name);
        p.is_ca = IsCa::ExplicitNoCa;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        p.use_authority_key_identifier_extension = true;
        let key = KeyPair::generate().map_err(make_err(&what))?;
        let cert = p.signed_by(&key, &self.issuer).map_err(make_err(&what))?;
        Ok((cert.pem(), key.serialize_pem()))
    }

    /// Writes the authority's certificate and key into `dir` (`ca.pem`, `ca.key`).
    pub fn write(&self, dir: &Path) -> Result<Identity, CertError> {
        write_identity(dir, "ca", &self.cert_pem, &self.key_pem)
    }
}

/// Writes `cert` and `key` as `<dir>/<stem>.pem` and `<dir>/<stem>.key` (the key created
/// 0600, never readable by others, even for a moment).
pub fn write_identity(
    dir: &Path,
    stem: &str,
    cert: &str,
    key: &str,
) -> Result<Identity, CertError> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::create_dir_all(dir).map_err(|e| io(dir, &e))?;
    let id = Identity {
        cert: dir.join(format!("{stem}.pem")),
        key: dir.join(format!("{stem}.key")),
    };
    std::fs::write(&id.cert, cert).map_err(|e| io(&id.cert, &e))?;
    let _ = std::fs::remove_file(&id.key);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&id.key)
        .map_err(|e| io(&id.key, &e))?;
    f.write_all(key.as_bytes()).map_err(|e| io(&id.key, &e))?;
    Ok(id)
}

/// A run's credentials in `dir`, made in one go: the authority (`ca.pem`, `ca.key`), the
/// learner host's certificate for `learner_names` (`learner.pem`, `learner.key`) and one
/// joining certificate (`join.pem`, `join.key`). The learner host's side and the joining
/// side.
pub fn make_run(
    dir: &Path,
    run: &str,
    learner_names: &[String],
) -> Result<(Credentials, Credentials), CertError> {
    let ca = Authority::new(run)?;
    let ca_files = ca.write(dir)?;
    let (cert, key) = ca.sign("learner host", learner_names, true)?;
    let learner = write_identity(dir, "learner", &cert, &key)?;
    let (cert, key) = ca.sign("actor host", &[], false)?;
    let join = write_identity(dir, "join", &cert, &key)?;
    Ok((
        Credentials {
            ca: ca_files.cert.clone(),
            identity: learner,
        },
        Credentials {
            ca: ca_files.cert,
            identity: join,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn days_become_calendar_dates() {
        assert_eq!(civil(0), (1970, 1, 1));
        assert_eq!(civil(-1), (1969, 12, 31));
        assert_eq!(civil(19_723), (2024, 1, 1));
        assert_eq!(civil(19_782), (2024, 2, 29));
        assert_eq!(civil(20_812), (2026, 12, 25));
    }

    #[test]
    fn a_runs_credentials_are_pem_files_with_private_keys() {
        let dir = std::env::temp_dir().join(format!("armrl-certs-{}", std::process::id()));
        let (learner, join) =
            make_run(&dir, "test", &["127.0.0.1".into(), "learner.local".into()]).unwrap();
        for c in [&learner, &join] {
            c.check().unwrap();
            let cert = std::fs::read_to_string(&c.identity.cert).unwrap();
            assert!(cert.starts_with("-----BEGIN CERTIFICATE-----"), "{cert}");
            let mode = std::fs::metadata(&c.identity.key)
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        assert_eq!(learner.ca, join.ca);
        // A key others may read is refused, naming the file and the fix.
        std::fs::set_permissions(&join.identity.key, std::fs::Permissions::from_mode(0o644))
            .unwrap();
        let e = join.check().unwrap_err().to_string();
        assert!(e.contains("join.key") && e.contains("chmod 600"), "{e}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
