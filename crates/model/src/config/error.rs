//! The config's errors: what was expected and what came, named by key
//! path; parsing with the place of a syntax error (never its text), and
//! bounded reading of a file.

use std::fmt;
use std::path::{Path, PathBuf};

use super::MAX_CONFIG_BYTES;

/// A configuration error: where, what value, which rule.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error text.
        reason: String,
    },
    /// The file is larger than [`MAX_CONFIG_BYTES`] (or endless, like
    /// `/dev/zero`); it was not read further.
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The most bytes a config or gains file may have.
        limit: u64,
    },
    /// The text is not TOML. The message gives the place and the reason
    /// but never the offending line: a mistyped path could point at any
    /// file, and its content must not end up in a log.
    Syntax {
        /// The file, `None` for text given directly (the embedded default).
        path: Option<PathBuf>,
        /// 1-based line of the error.
        line: usize,
        /// 1-based column (in characters) of the error.
        column: usize,
        /// What the TOML parser expected.
        reason: String,
    },
    /// The TOML did not fit the schema.
    Parse {
        /// Key path where it failed ("." for the root).
        key: String,
        /// What was wrong.
        reason: String,
    },
    /// A value broke a rule.
    Invalid {
        /// Key path, e.g. `beam.length`.
        key: String,
        /// The value as written.
        value: String,
        /// The rule, e.g. `must be > 0`.
        rule: String,
    },
}

impl ConfigError {
    /// The key path the error is about.
    pub fn key(&self) -> &str {
        match self {
            Self::Io { .. } | Self::TooLarge { .. } | Self::Syntax { .. } => "",
            Self::Parse { key, .. } | Self::Invalid { key, .. } => key,
        }
    }

    pub(super) fn invalid(
        key: impl Into<String>,
        value: impl fmt::Debug,
        rule: impl Into<String>,
    ) -> Self {
        // `{:?}` of an f64 is its shortest round-trip form with an exponent
        // for large and small values (1e308, 1e-7), never 309 digits.
        Self::Invalid {
            key: key.into(),
            value: format!("{value:?}"),
            rule: rule.into(),
        }
    }

    /// The same error, said of the file at `path` (syntax errors only: the
    /// others name their key or file already).
    pub(super) fn in_file(self, file: &Path) -> Self {
        match self {
            Self::Syntax {
                path: None,
                line,
                column,
                reason,
            } => Self::Syntax {
                path: Some(file.to_path_buf()),
                line,
                column,
                reason,
            },
            other => other,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, reason } => write!(f, "cannot read {}: {reason}", path.display()),
            Self::TooLarge { path, limit } => write!(
                f,
                "{}: larger than {limit} bytes, the most a config or gains file may have; not read",
                path.display()
            ),
            Self::Syntax {
                path,
                line,
                column,
                reason,
            } => {
                let file = path
                    .as_ref()
                    .map_or_else(|| "config text".to_string(), |p| p.display().to_string());
                write!(
                    f,
                    "{file}: line {line}, column {column}: not valid TOML: {reason}"
                )
            }
            Self::Parse { key, reason } => write!(f, "{key}: {reason}"),
            Self::Invalid { key, value, rule } => write!(f, "{key} = {value}: {rule}"),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Several errors found in one pass.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigErrors(pub Vec<ConfigError>);

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigErrors {}

impl From<ConfigError> for ConfigErrors {
    fn from(e: ConfigError) -> Self {
        Self(vec![e])
    }
}

/// Parses any serde type from TOML text, naming the key path on failure.
/// A syntax error gives its line and column and the parser's reason, never
/// the text itself ([`ConfigError::Syntax`]).
pub fn parse_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| {
        let (line, column) = e
            .span()
            .map_or((1, 1), |span| line_column(text, span.start));
        ConfigError::Syntax {
            path: None,
            line,
            column,
            reason: one_line(e.message()),
        }
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = one_line(inner.message());
        // A missing field is reported at its parent; name the field itself.
        let key = match reason
            .strip_prefix("missing field `")
            .and_then(|r| r.split('`').next())
        {
            Some(field) if path == "." => field.to_string(),
            Some(field) => format!("{path}.{field}"),
            None => path,
        };
        ConfigError::Parse { key, reason }
    })
}

/// The 1-based line and column (in characters) of byte offset `at`.
fn line_column(text: &str, at: usize) -> (usize, usize) {
    let mut at = at.min(text.len());
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before, |i| &before[i + 1..])
        .chars()
        .count()
        + 1;
    (line, column)
}

fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// Reads a text file of at most [`MAX_CONFIG_BYTES`]. Reading stops one byte
/// past the limit, so an endless file (`/dev/zero`) costs 1 MiB, not all
/// memory.
pub fn read_bounded(p: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let io = |e: std::io::Error| ConfigError::Io {
        path: p.to_path_buf(),
        reason: e.to_string(),
    };
    let file = std::fs::File::open(p).map_err(io)?;
    let mut bytes = Vec::new();
    file.take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ConfigError::TooLarge {
            path: p.to_path_buf(),
            limit: MAX_CONFIG_BYTES,
        });
    }
    String::from_utf8(bytes).map_err(|e| ConfigError::Io {
        path: p.to_path_buf(),
        reason: format!(
            "not UTF-8 text (invalid byte at offset {})",
            e.utf8_error().valid_up_to()
        ),
    })
}

pub(super) fn prefix_with(e: ConfigError, prefix: &str) -> ConfigError {
    match e {
        ConfigError::Parse { key, reason } => ConfigError::Parse {
            key: format!("{prefix}.{key}"),
            reason,
        },
        other => other,
    }
}

impl From<crate::identify::PlanError> for ConfigError {
    fn from(e: crate::identify::PlanError) -> Self {
        match e {
            crate::identify::PlanError::Invalid { key, value, rule } => Self::Invalid {
                key: key.to_string(),
                value,
                rule,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::*;

    #[test]
    fn missing_key_is_named() {
        let text = DEFAULT_TOML.replace("flexural_rigidity", "#flexural_rigidity");
        let e = Config::from_toml(&text).unwrap_err();
        assert_eq!(e.0[0].key(), "beam.flexural_rigidity", "{e}");
    }

    #[test]
    fn syntax_errors_give_the_place_but_never_the_text() {
        let secret = "x = [\nroot:x:0:0:secret\n";
        let e = parse_toml::<Gains>(secret).unwrap_err();
        let msg = e.to_string();
        assert!(!msg.contains("root") && !msg.contains("secret"), "{msg}");
        assert!(msg.contains("line 2"), "{msg}");
        match e {
            ConfigError::Syntax { line, column, .. } => assert!(line == 2 && column >= 1),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn files_are_read_only_up_to_the_limit() {
        let e = Config::from_file(Path::new("/dev/zero")).unwrap_err();
        assert!(
            matches!(&e.0[0], ConfigError::TooLarge { limit, .. } if *limit == MAX_CONFIG_BYTES),
            "{e}"
        );
        assert!(e.to_string().contains("/dev/zero"), "{e}");
    }
}
