//! Where the flexlink processes of one user find each other: the iceoryx2
//! *domain* (its root path and its file prefix), private to the user by
//! default.
//!
//! # Why not iceoryx2's built-in default
//!
//! iceoryx2's built-in domain (root path `/tmp/iceoryx2/`, prefix `iox2_`)
//! is one name space for every user of the machine. Its global management
//! segment (`/dev/shm/iox2_…_node.…global_mgmt`, a node counter) is created
//! world-writable by design, and its name does not depend on the root path.
//! Another local user who truncates it, or creates it before the owner
//! starts, makes every later node creation of the owner hang or fail
//! (`UnableToGenerateUniqueNodeId`). So no flexlink process uses that
//! domain unless told to.
//!
//! # Which domain a process uses
//!
//! In this order ([`resolve`]):
//! 1. an explicit iceoryx2 config file (`--iceoryx-config FILE`, as the
//!    deployed units do with `/etc/flexlink/iceoryx2.toml`);
//! 2. the file named by the environment variable [`CONFIG_ENV`]
//!    (`FLEXLINK_ICEORYX_CONFIG`), the way to point every flexlink process
//!    of a shell, a test run or an operator account at one shared domain
//!    on purpose;
//! 3. otherwise the user's **private domain**: a directory that only this
//!    user can write, holding a generated iceoryx2 config
//!    (`iceoryx2.toml`, mode 0600) with the root path `<dir>/iceoryx2/` and
//!    a prefix `flexlink_<16 random hex digits>_` drawn once. The directory
//!    is the first that fits of
//!    - `$XDG_RUNTIME_DIR/flexlink` (a desktop or `systemd --user` session),
//!    - `/run/flexlink` if it exists and belongs to this user (the service
//!      user of the deployed units, whose `RuntimeDirectory=` it is),
//!    - `$TMPDIR/flexlink-<uid>` (else `/tmp/flexlink-<uid>`), created
//!      0700.
//!
//! A directory that exists but belongs to another user, or that group or
//! others may write, is refused with [`DomainError`]: someone else could
//! read or replace the config. The random prefix puts every shared-memory
//! segment of the domain under a name no other user can guess before it
//! exists, so none can be created in advance; and after the first node is
//! created, [`harden`] makes the domain's global management segment
//! owner-only (0600), so no other user can open it later either.
//!
//! Loading the config explicitly also keeps iceoryx2 from searching for a
//! config file of its own and printing "No config file was loaded, a config
//! with default values will be used" on every CLI call.
//!
//! # Checking a config file
//! [`load_file`] reads and checks the file itself instead of handing it to
//! `iceoryx2::config::Config::from_file`, which reads any bytes into a
//! `String` unchecked: 3000 random bytes then panicked inside the TOML
//! lexer (a string sliced inside a multi-byte character), on whichever
//! thread opened the services first. The file is read up to
//! [`MAX_CONFIG_BYTES`], must be UTF-8 text, TOML, of iceoryx2's schema,
//! and use only keys that iceoryx2 knows (it ignores unknown keys without
//! a word, so a typo silently falls back to a built-in value, and random
//! TOML would pass as its built-in domain). Every refusal is a
//! [`ConfigProblem`]; none quotes the file's
//! bytes (a line, a value): a mistyped path may name any file. The
//! binaries load the config this way before they start any thread, and
//! exit 2 on a refusal.
//!
//! iceoryx2 makes every service file and segment owner-only anyway: the
//! services of one domain are shared by the processes of **one user**. A
//! second account (an operator's) reaches the deployed controller by
//! running the CLI as the service user with the deployed config:
//! `sudo -u flexlink flexlink status --iceoryx-config
//! /etc/flexlink/iceoryx2.toml`.

use core::fmt;
use std::io::{Read, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

/// The environment variable that names an iceoryx2 config file for every
/// flexlink process that is given none on its command line.
pub const CONFIG_ENV: &str = "FLEXLINK_ICEORYX_CONFIG";

/// The file name of the generated config inside the private directory.
pub const CONFIG_FILE: &str = "iceoryx2.toml";

/// The start of the generated prefix; 16 random hex digits and `_` follow.
pub const PREFIX_STEM: &str = "flexlink_";

/// Where the iceoryx2 config of this process came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// A file named on the command line.
    Explicit(PathBuf),
    /// The file named by [`CONFIG_ENV`].
    Environment(PathBuf),
    /// The user's private domain: its generated config file.
    Private(PathBuf),
}

impl Source {
    /// The config file.
    pub fn path(&self) -> &Path {
        match self {
            Self::Explicit(p) | Self::Environment(p) | Self::Private(p) => p,
        }
    }
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Explicit(p) => write!(f, "{} (--iceoryx-config)", p.display()),
            Self::Environment(p) => write!(f, "{} (${CONFIG_ENV})", p.display()),
            Self::Private(p) => write!(f, "{} (this user's private domain)", p.display()),
        }
    }
}

/// Why the private domain could not be set up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DomainError {
    /// A directory or file of the domain is owned by another user.
    ForeignOwner {
        /// The path.
        path: PathBuf,
        /// Its owner.
        owner: u32,
        /// This process's effective uid.
        expected: u32,
    },
    /// A directory or file of the domain may be written by group or others.
    Writable {
        /// The path.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The path is not a directory (or not a regular file), e.g. a symlink.
    NotAPlainEntry {
        /// The path.
        path: PathBuf,
        /// What was expected: "directory" or "regular file".
        expected: &'static str,
    },
    /// A file system operation failed.
    Io {
        /// The path.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The OS error.
        reason: String,
    },
    /// The config file was refused ([`load_file`]).
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        problem: ConfigProblem,
    },
}

/// The most bytes an iceoryx2 config file may have (1 MiB, as flexlink's
/// own config; the deployed one is 3 kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// What is wrong with an iceoryx2 config file. No variant holds bytes or
/// lines of the file; a key is held as the file spells it, and printed
/// escaped and shortened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConfigProblem {
    /// It could not be opened or read.
    Unreadable {
        /// The OS error.
        reason: String,
    },
    /// It is larger than [`MAX_CONFIG_BYTES`] (or endless, `/dev/zero`).
    TooLarge {
        /// The limit [bytes].
        limit: u64,
    },
    /// It is not UTF-8 text.
    NotText {
        /// The offset of the first byte that is not [bytes].
        offset: usize,
    },
    /// It is text but not TOML.
    Syntax {
        /// 1-based line.
        line: usize,
        /// 1-based column, in characters.
        column: usize,
        /// What the TOML parser expected (quoted text left out).
        reason: String,
    },
    /// It is TOML but does not fit iceoryx2's schema.
    Schema {
        /// The key path where it failed (`.` for the top).
        key: String,
        /// What was expected (quoted values left out).
        reason: String,
    },
    /// A key that iceoryx2 0.10 does not know (it would ignore it).
    UnknownKey {
        /// The key path.
        key: String,
    },
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unreadable { reason } => write!(f, "cannot read it: {reason}"),
            Self::TooLarge { limit } => write!(
                f,
                "larger than {limit} bytes, the most an iceoryx2 config may have; not read"
            ),
            Self::NotText { offset } => write!(
                f,
                "expected UTF-8 TOML text, got a byte that is not UTF-8 at offset {offset}"
            ),
            Self::Syntax {
                line,
                column,
                reason,
            } => write!(f, "line {line}, column {column}: not valid TOML: {reason}"),
            Self::Schema { key, reason } => write!(
                f,
                "key {}: expected an iceoryx2 0.10 config value: {reason}",
                shown_key(key)
            ),
            Self::UnknownKey { key } => write!(
                f,
                "key {}: not an iceoryx2 0.10 config key (iceoryx2 would ignore it and use its \
                 built-in value)",
                shown_key(key)
            ),
        }
    }
}

/// A key path for a message: printable ASCII (`char::escape_default`), at
/// most 80 characters.
fn shown_key(key: &str) -> String {
    let escaped: String = key.chars().flat_map(char::escape_default).collect();
    let mut out: String = escaped.chars().take(80).collect();
    if escaped.chars().count() > 80 {
        out.push_str("...");
    }
    out
}

/// A parser's or serde's reason for a message: one line, text in double
/// or single quotes (a value, which may come from the file) replaced by
/// `...`, only printable ASCII (anything else becomes `?`), at most 200
/// characters. Backticks quote the parser's own tokens and are kept.
/// Works on characters, never on byte offsets.
fn shown_reason(reason: &str) -> String {
    let mut out = String::new();
    let mut quote: Option<char> = None;
    let mut token = false;
    for c in reason.chars() {
        let printable = if c.is_ascii_graphic() || c == ' ' {
            c
        } else if c.is_whitespace() {
            ' '
        } else {
            '?'
        };
        match quote {
            Some(q) if c == q => {
                out.push_str("...");
                out.push(c);
                quote = None;
            }
            Some(_) => {}
            None if c == '`' => {
                token = !token;
                out.push(c);
            }
            None if !token && (c == '"' || c == '\'') => {
                out.push(c);
                quote = Some(c);
            }
            None => out.push(printable),
        }
    }
    if quote.is_some() {
        out.push_str("...");
    }
    let out = out.split_whitespace().collect::<Vec<_>>().join(" ");
    let mut short: String = out.chars().take(200).collect();
    if out.chars().count() > 200 {
        short.push_str("...");
    }
    short
}

/// The 1-based line and column (in characters) of byte offset `at` of
/// `text` (moved back to a character boundary first).
fn line_column(text: &str, at: usize) -> (usize, usize) {
    let mut at = at.min(text.len());
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let before = text.get(..at).unwrap_or_default();
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// The key paths of `table` that `known` (iceoryx2's own serialisation of
/// the parsed config) lacks, depth first.
fn unknown_keys(table: &toml::Table, known: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match (v, known.get(k)) {
            (_, None) => out.push(path),
            (toml::Value::Table(sub), Some(toml::Value::Table(ksub))) => {
                unknown_keys(sub, ksub, &path, out)
            }
            _ => {}
        }
    }
}

/// Reads at most [`MAX_CONFIG_BYTES`] of `path`.
fn read_bounded(path: &Path) -> Result<Vec<u8>, ConfigProblem> {
    let unreadable = |e: std::io::Error| ConfigProblem::Unreadable {
        reason: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(unreadable)?;
    let mut bytes = Vec::new();
    file.take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(unreadable)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(ConfigProblem::TooLarge {
            limit: MAX_CONFIG_BYTES,
        });
    }
    Ok(bytes)
}

/// Checks iceoryx2 config `text` (see the module docs) and returns the
/// config it describes.
pub fn parse_config(text: &str) -> Result<Config, ConfigProblem> {
    let table: toml::Table = toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map_or((1, 1), |s| line_column(text, s.start));
        ConfigProblem::Syntax {
            line,
            column,
            reason: shown_reason(e.message()),
        }
    })?;
    let config: Config = serde_path_to_error::deserialize(toml::Value::Table(table.clone()))
        .map_err(|e| ConfigProblem::Schema {
            key: e.path().to_string(),
            reason: shown_reason(&e.into_inner().to_string()),
        })?;
    // iceoryx2 serialises every key it knows (with the values just read).
    let known = match toml::Value::try_from(&config) {
        Ok(toml::Value::Table(t)) => t,
        _ => toml::Table::new(),
    };
    let mut unknown = Vec::new();
    unknown_keys(&table, &known, "", &mut unknown);
    match unknown.into_iter().next() {
        Some(key) => Err(ConfigProblem::UnknownKey { key }),
        None => Ok(config),
    }
}

impl fmt::Display for DomainError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hint = format!(
            "set XDG_RUNTIME_DIR to a directory of your own, or name a config with \
             --iceoryx-config or ${CONFIG_ENV}"
        );
        match self {
            Self::ForeignOwner {
                path,
                owner,
                expected,
            } => write!(
                f,
                "private iceoryx2 domain {}: owned by uid {owner}, expected uid {expected} \
                 (another user may have created it to reach flexlink's services); {hint}",
                path.display()
            ),
            Self::Writable { path, mode } => write!(
                f,
                "private iceoryx2 domain {}: mode {mode:04o}, expected no write access for group \
                 or others; {hint}",
                path.display()
            ),
            Self::NotAPlainEntry { path, expected } => write!(
                f,
                "private iceoryx2 domain {}: expected a {expected}, found something else \
                 (a symlink?); {hint}",
                path.display()
            ),
            Self::Io {
                path,
                action,
                reason,
            } => write!(
                f,
                "private iceoryx2 domain {}: cannot {action}: {reason}",
                path.display()
            ),
            Self::Config { path, problem } => {
                write!(f, "iceoryx2 config {}: {problem}", path.display())
            }
        }
    }
}

impl std::error::Error for DomainError {}

fn euid() -> u32 {
    // SAFETY: geteuid(2) has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

fn io_error(path: &Path, action: &'static str, e: &std::io::Error) -> DomainError {
    DomainError::Io {
        path: path.to_path_buf(),
        action,
        reason: e.to_string(),
    }
}

/// Checks that `path` is a directory (`dir`) or regular file (`!dir`), not
/// a symlink, owned by this user and not writable by group or others.
fn check_private(path: &Path, dir: bool) -> Result<(), DomainError> {
    let meta = std::fs::symlink_metadata(path).map_err(|e| io_error(path, "inspect", &e))?;
    let plain = if dir {
        meta.file_type().is_dir()
    } else {
        meta.file_type().is_file()
    };
    if !plain {
        return Err(DomainError::NotAPlainEntry {
            path: path.to_path_buf(),
            expected: if dir { "directory" } else { "regular file" },
        });
    }
    if meta.uid() != euid() {
        return Err(DomainError::ForeignOwner {
            path: path.to_path_buf(),
            owner: meta.uid(),
            expected: euid(),
        });
    }
    let mode = meta.mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(DomainError::Writable {
            path: path.to_path_buf(),
            mode,
        });
    }
    Ok(())
}

/// Whether `path` is a directory owned by this user that group and others
/// cannot write (a candidate that exists and fits).
fn fits(path: &Path) -> bool {
    check_private(path, true).is_ok()
}

/// The private directory of this user (see the module docs), created if it
/// is the `$TMPDIR` fallback or the `flexlink` entry of `$XDG_RUNTIME_DIR`.
pub fn private_dir() -> Result<PathBuf, DomainError> {
    if let Some(xdg) = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from)
        && xdg.is_absolute()
        && fits(&xdg)
    {
        return ensure_dir(&xdg.join("flexlink"));
    }
    let run = Path::new("/run/flexlink");
    if fits(run) {
        return Ok(run.to_path_buf());
    }
    ensure_dir(&std::env::temp_dir().join(format!("flexlink-{}", euid())))
}

/// Creates `dir` (0700) if it is missing, then checks it.
fn ensure_dir(dir: &Path) -> Result<PathBuf, DomainError> {
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io_error(dir, "create", &e)),
    }
    check_private(dir, true)?;
    Ok(dir.to_path_buf())
}

/// 16 random hex digits from the kernel.
fn random_hex() -> Result<String, DomainError> {
    let path = Path::new("/dev/urandom");
    let mut bytes = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|e| io_error(path, "read", &e))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The text of a generated private config.
fn private_config_text(dir: &Path, token: &str) -> String {
    format!(
        "# The private iceoryx2 domain of uid {uid}, written by flexlink on first use.\n\
         # Every flexlink process of this user that is given no --iceoryx-config (and\n\
         # no ${CONFIG_ENV}) loads this file. The random prefix names every shared-\n\
         # memory segment of the domain; no other user can guess it in advance.\n\
         # Delete the directory to start afresh (stop every flexlink process first).\n\
         [global]\n\
         root-path = \"{root}/\"\n\
         prefix = \"{PREFIX_STEM}{token}_\"\n",
        uid = euid(),
        root = dir.join("iceoryx2").display(),
    )
}

/// The private config file, written (atomically, 0600) if it is missing.
pub fn private_config_file() -> Result<PathBuf, DomainError> {
    let dir = private_dir()?;
    let file = dir.join(CONFIG_FILE);
    if std::fs::symlink_metadata(&file).is_err() {
        let token = random_hex()?;
        let tmp = dir.join(format!(".{CONFIG_FILE}.{}.{token}", std::process::id()));
        let written = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)
            .and_then(|mut f| {
                f.write_all(private_config_text(&dir, &token).as_bytes())?;
                f.sync_all()
            });
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(io_error(&tmp, "write", &e));
        }
        // A hard link never replaces: if another process won the race, its
        // file stays and ours goes.
        let linked = std::fs::hard_link(&tmp, &file);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(io_error(&file, "create", &e)),
        }
    }
    check_private(&file, false)?;
    Ok(file)
}

/// Loads an iceoryx2 config file (without iceoryx2's own search, so
/// without its "No config file was loaded" warning), checked as the module
/// docs say: at most [`MAX_CONFIG_BYTES`], UTF-8 TOML text of iceoryx2's
/// schema, only known keys. Never panics.
pub fn load_file(path: &Path) -> Result<Config, DomainError> {
    let refused = |problem| DomainError::Config {
        path: path.to_path_buf(),
        problem,
    };
    let bytes = read_bounded(path).map_err(refused)?;
    let text = String::from_utf8(bytes).map_err(|e| {
        refused(ConfigProblem::NotText {
            offset: e.utf8_error().valid_up_to(),
        })
    })?;
    parse_config(&text).map_err(refused)
}

/// Which config this process uses (see the module docs): `explicit`, else
/// [`CONFIG_ENV`], else the private domain (set up if needed).
pub fn resolve(explicit: Option<&Path>) -> Result<Source, DomainError> {
    if let Some(p) = explicit {
        return Ok(Source::Explicit(p.to_path_buf()));
    }
    if let Some(p) = std::env::var_os(CONFIG_ENV).filter(|v| !v.is_empty()) {
        return Ok(Source::Environment(PathBuf::from(p)));
    }
    private_config_file().map(Source::Private)
}

/// Resolves and loads the config in one step, and makes it the process's
/// global iceoryx2 config if none is set yet.
///
/// Why the global one: iceoryx2 0.10 cleans a dead node whose details file
/// is gone (a process killed while its node was being created or removed)
/// with `Config::global_config()`, not with the config it was listed under
/// (`DeadNodeView::try_remove_stale_resources`). Left unset, that falls
/// back to iceoryx2's own file search, prints "No config file was loaded"
/// and looks for the node in the default root, so the node is never
/// cleaned and every later start warns again. A process uses one domain,
/// so the first config it loads is the right fallback.
pub fn load(explicit: Option<&Path>) -> Result<(Config, Source), DomainError> {
    let source = resolve(explicit)?;
    let config = load_file(source.path())?;
    install_global(source.path());
    Ok((config, source))
}

/// Sets `path` as iceoryx2's global config unless one is already set (then
/// it is a no-op). A failure only loses the fallback described at [`load`].
fn install_global(path: &Path) {
    let text = path.to_string_lossy();
    if let Ok(file) = FilePath::new(text.as_bytes())
        && let Err(e) = Config::setup_global_config_from_file(&file)
    {
        tracing::debug!(
            "{}: not set as the global iceoryx2 config: {e:?}",
            path.display()
        );
    }
}

/// Where POSIX shared memory lives on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Makes the domain's global management segment (iceoryx2 creates it
/// world-writable) owner-only, for a private domain; call it after a node
/// exists. Segments of other users are left alone and reported. Returns how
/// many segments were changed. Not for the RT thread.
pub fn harden(config: &Config, source: &Source) -> usize {
    if !matches!(source, Source::Private(_)) {
        return 0;
    }
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return 0;
    };
    let mut changed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(&prefix) && name.ends_with("global_mgmt")) {
            continue;
        }
        let path = entry.path();
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.uid() != euid() {
            tracing::warn!(
                "{}: a segment of this user's private iceoryx2 domain is owned by uid {} \
                 (expected {}); delete it and restart",
                path.display(),
                meta.uid(),
                euid()
            );
            continue;
        }
        if meta.mode() & 0o077 != 0
            && std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).is_ok()
        {
            changed += 1;
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_config_parses_to_the_domain() {
        let dir = std::env::temp_dir().join(format!("flexlink-domain-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let dir = ensure_dir(&dir).unwrap();
        let text = private_config_text(&dir, "0123456789abcdef");
        let file = dir.join(CONFIG_FILE);
        std::fs::write(&file, text).unwrap();
        let c = load_file(&file).unwrap();
        assert_eq!(c.global.prefix.to_string(), "flexlink_0123456789abcdef_");
        assert_eq!(
            c.global.root_path().to_string(),
            format!("{}/", dir.join("iceoryx2").display())
        );
        // Everything else keeps iceoryx2's defaults.
        assert_eq!(
            c.defaults.publish_subscribe.max_publishers,
            Config::default().defaults.publish_subscribe.max_publishers
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn writable_or_foreign_directories_are_refused() {
        let dir = std::env::temp_dir().join(format!("flexlink-domain-open-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        assert!(matches!(
            ensure_dir(&dir),
            Err(DomainError::Writable { mode: 0o777, .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
        let link =
            std::env::temp_dir().join(format!("flexlink-domain-link-{}", std::process::id()));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/", &link).unwrap();
        assert!(matches!(
            ensure_dir(&link),
            Err(DomainError::NotAPlainEntry { .. })
        ));
        std::fs::remove_file(&link).unwrap();
    }

    fn problem(text: &str) -> ConfigProblem {
        parse_config(text).expect_err("should be refused")
    }

    const DOMAIN: &str = "[global]\nroot-path = \"/tmp/x/\"\nprefix = \"flexlink_t_\"\n";

    #[test]
    fn a_config_must_be_utf8_toml_of_known_keys() {
        assert!(parse_config(DOMAIN).is_ok());
        // Random bytes: refused with the offset, nothing of the bytes.
        let dir =
            std::env::temp_dir().join(format!("flexlink-domain-bytes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        let file = dir.join("garbage.toml");
        let mut bytes = b"[global]\nprefix = \"".to_vec();
        bytes.extend([0xe2, 0x82, 0x28, 0xff, 0x00, 0x1b]);
        std::fs::write(&file, &bytes).unwrap();
        let e = load_file(&file).unwrap_err();
        assert!(
            matches!(
                &e,
                DomainError::Config {
                    problem: ConfigProblem::NotText { offset: 19 },
                    ..
                }
            ),
            "{e:?}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("garbage.toml") && msg.contains("offset 19"),
            "{msg}"
        );
        // Endless: read up to the limit only.
        let e = load_file(Path::new("/dev/zero")).unwrap_err();
        assert!(e.to_string().contains("larger than 1048576 bytes"), "{e}");
        let e = load_file(&dir.join("missing.toml")).unwrap_err();
        assert!(
            e.to_string().contains("missing.toml: cannot read it"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refusals_never_quote_the_file() {
        // A syntax error inside multi-byte characters gives a place.
        match problem("[global]\nprefix = \"ä€\u{1F600}\n root-path = ü") {
            ConfigProblem::Syntax {
                line,
                column,
                reason,
            } => {
                assert!(line >= 2 && column >= 1, "{line}:{column}");
                assert!(reason.is_ascii() && !reason.contains('ü'), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        // A wrong type names the key, not the value.
        let p = problem(
            "[global]\nroot-path = \"/tmp/x/\"\nprefix = \"p_\"\ncreation-timeout = \"secretvalue\"\n",
        );
        let msg = p.to_string();
        assert!(matches!(p, ConfigProblem::Schema { .. }), "{p:?}");
        assert!(msg.contains("global.creation-timeout"), "{msg}");
        assert!(!msg.contains("secretvalue"), "{msg}");
        // An unknown key is named (escaped), a typo is not ignored.
        let p = problem(&format!(
            "{DOMAIN}[global.node]\ncleanup-dead-nodes-on-creaton = true\n"
        ));
        assert_eq!(
            p,
            ConfigProblem::UnknownKey {
                key: "global.node.cleanup-dead-nodes-on-creaton".into()
            }
        );
        let p = problem(&format!("{DOMAIN}\"\\u0007bell\" = 1\n"));
        assert!(p.to_string().contains("\\u{7}bell"), "{p}");
        assert!(p.to_string().is_ascii(), "{p}");
        assert!(!p.to_string().contains('\u{7}'), "{p}");
        // Valid TOML that is no iceoryx2 config at all.
        assert!(matches!(
            problem("a = 1\n"),
            ConfigProblem::UnknownKey { .. }
        ));
        // A partial config (or none at all) keeps iceoryx2's defaults.
        assert!(parse_config("").is_ok());
        assert!(parse_config("[global]\nprefix = \"p_\"\n").is_ok());
    }

    #[test]
    fn shown_reasons_are_short_printable_ascii() {
        assert_eq!(
            shown_reason("invalid type: string \"abc\", expected u64"),
            "invalid type: string \"...\", expected u64"
        );
        assert_eq!(
            shown_reason("invalid basic string, expected `\"`"),
            "invalid basic string, expected `\"`"
        );
        assert_eq!(shown_reason("a\nb\u{0}c€"), "a b?c?");
        assert!(shown_reason(&"x".repeat(500)).chars().count() <= 203);
        assert_eq!(shown_key(&"é".repeat(100)).chars().count(), 83);
        assert!(shown_key("é\u{7}").is_ascii());
        assert_eq!(line_column("ä\nöü", 5), (2, 2));
        assert_eq!(line_column("ä\nöü", 4), (2, 1));
    }
}
