//! The project's TOML files (capture manifests and device files, material configs and
//! descriptions, scenes): one way to read them and one error that names the file and, where
//! a value is wrong, the field as a TOML path. A file is read only if it is a regular file of
//! at most [`MAX_BYTES`] (a FIFO or `/dev/zero` named as a scene or manifest would block or
//! never end).

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// The longest TOML file read: a manifest listing every one of 8 712 images explicitly is
/// about 1 MB.
pub const MAX_BYTES: u64 = 64 << 20;

/// Why a TOML file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("cannot read '{path}': {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Malformed TOML, or a missing, unknown or mistyped field.
    #[error("'{path}' is not a valid {kind}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the file should be ("capture manifest", "scene", ...).
        kind: &'static str,
        /// The parser's message, naming the field and line.
        message: String,
    },
    /// A field parsed but its value cannot work.
    #[error("'{path}': field `{field}`: {message}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The field, as a TOML path.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },
}

impl FileError {
    /// A [`FileError::Field`] of `path`.
    pub fn field(path: &Path, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Field {
            path: path.to_owned(),
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Reads the text of the TOML file `path` (a regular file of at most [`MAX_BYTES`]).
pub fn read(path: &Path) -> Result<String, FileError> {
    crate::io::read_text_capped(path, MAX_BYTES).map_err(|source| FileError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Parses `text` (of the file `path`, which should be a `kind`) into `T`.
pub fn parse<T: DeserializeOwned>(
    text: &str,
    path: &Path,
    kind: &'static str,
) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e: toml::de::Error| FileError::Parse {
        path: path.to_owned(),
        kind,
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_file_the_kind_and_the_field() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct T {
            a: u32,
        }
        let p = Path::new("x.toml");
        let e = parse::<T>("a = \"one\"", p, "scene")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("'x.toml' is not a valid scene: ") && e.contains('a'),
            "{e}"
        );
        assert_eq!(
            FileError::field(p, "a", "too big").to_string(),
            "'x.toml': field `a`: too big"
        );
        let e = read(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(
            e.starts_with("cannot read '/dev/zero': not a regular file"),
            "{e}"
        );
    }
}
