//! The credentials both sides of a cross-host run name with `--secret-file FILE`: one line
//! `user:password`, readable by its owner only. The learner host hands the file to Zenoh as
//! its user–password dictionary (Zenoh reads the same format: the user before the first
//! `:`, the password after it, both trimmed); an actor host presents the pair. Nothing
//! listens without one.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

/// The shortest password accepted.
pub const MIN_PASSWORD_LEN: usize = 8;

/// Credentials read from a secret file.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret {
    /// The file they came from (the learner host's Zenoh reads it again as its dictionary).
    pub path: PathBuf,
    /// The user name.
    pub user: String,
    /// The password.
    pub password: String,
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Secret")
            .field("path", &self.path)
            .field("user", &self.user)
            .field("password", &"…")
            .finish()
    }
}

/// A secret file that cannot be used, with what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    /// The file cannot be read.
    #[error("cannot read the secret file {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The system's error.
        source: std::io::Error,
    },
    /// Other users may read it.
    #[error(
        "the secret file {} can be read by other users (mode {mode:03o}): it holds the run's credentials; make it private with `chmod 600 {}`",
        path.display(),
        path.display()
    )]
    Permissions {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// Its contents are not one `user:password` line.
    #[error("the secret file {} {problem}; it must hold one line `user:password` (a password of at least {MIN_PASSWORD_LEN} characters)", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl Secret {
    /// Reads and checks `path`: a regular file, private to its owner, holding one
    /// `user:password` line.
    pub fn read(path: &Path) -> Result<Self, SecretError> {
        let read = |source| SecretError::Read {
            path: path.to_owned(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(read)?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(SecretError::Permissions {
                path: path.to_owned(),
                mode,
            });
        }
        let text = std::fs::read_to_string(path).map_err(read)?;
        Self::parse(path, &text)
    }

    /// The credentials in `text`, the contents of `path`.
    pub fn parse(path: &Path, text: &str) -> Result<Self, SecretError> {
        let format = |problem: &str| SecretError::Format {
            path: path.to_owned(),
            problem: problem.to_owned(),
        };
        let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
        let line = lines.next().ok_or_else(|| format("is empty"))?;
        if lines.next().is_some() {
            return Err(format("has more than one line"));
        }
        let (user, password) = line
            .split_once(':')
            .ok_or_else(|| format("has no `:` between user and password"))?;
        let (user, password) = (user.trim(), password.trim());
        if user.is_empty() {
            return Err(format("has an empty user name"));
        }
        if user.chars().any(char::is_whitespace) {
            return Err(format("has white space in its user name"));
        }
        if password.chars().count() < MIN_PASSWORD_LEN {
            return Err(format(&format!(
                "has a password of {} characters",
                password.chars().count()
            )));
        }
        Ok(Self {
            path: path.to_owned(),
            user: user.to_owned(),
            password: password.to_owned(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Secret, SecretError> {
        Secret::parse(Path::new("run.secret"), text)
    }

    #[test]
    fn one_line_of_user_and_password_is_read_as_zenoh_reads_it() {
        let s = parse("  lab : correct horse:battery \n\n").unwrap();
        assert_eq!(
            (s.user.as_str(), s.password.as_str()),
            ("lab", "correct horse:battery")
        );
        assert!(
            !format!("{s:?}").contains("horse"),
            "Debug hides the password"
        );
    }

    #[test]
    fn malformed_contents_are_refused_naming_the_file_and_the_problem() {
        for (text, problem) in [
            ("", "is empty"),
            ("lab:12345678\nother:12345678", "more than one line"),
            ("lab 12345678", "no `:`"),
            (":12345678", "empty user"),
            ("a lab:12345678", "white space"),
            ("lab:short", "password of 5 characters"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(
                e.contains("run.secret") && e.contains(problem),
                "{text:?}: {e}"
            );
        }
    }

    #[test]
    fn a_file_others_can_read_is_refused_and_a_private_one_accepted() {
        let dir = std::env::temp_dir().join(format!("armrl-secret-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.secret");
        std::fs::write(&path, "lab:correct-horse\n").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Secret::read(&path).unwrap_err().to_string();
        assert!(e.contains("mode 644") && e.contains("chmod 600"), "{e}");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(Secret::read(&path).unwrap().user, "lab");
        let missing = Secret::read(&dir.join("nope")).unwrap_err().to_string();
        assert!(missing.contains("nope"), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
