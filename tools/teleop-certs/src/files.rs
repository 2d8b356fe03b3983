//! Writing files with a given mode, refusing or replacing existing ones.

use std::fs::{DirBuilder, OpenOptions, Permissions};
use std::io::Write as _;
use std::os::unix::fs::{DirBuilderExt as _, OpenOptionsExt as _, PermissionsExt as _};
use std::path::Path;

use crate::Error;

/// Mode of private keys.
pub const PRIVATE_KEY_MODE: u32 = 0o600;
/// Mode of certificates and configuration files.
pub const PUBLIC_FILE_MODE: u32 = 0o644;
/// Mode of a directory this crate creates (it holds private keys).
pub const DIR_MODE: u32 = 0o700;

/// Creates `dir` (and its parents) with [`DIR_MODE`] if it does not exist; an existing
/// directory is left as it is.
pub(crate) fn create_dir(dir: &Path) -> Result<(), Error> {
    DirBuilder::new()
        .recursive(true)
        .mode(DIR_MODE)
        .create(dir)
        .map_err(Error::io("creating directory", dir))
}

/// Writes `contents` to `path` with exactly `mode`.
///
/// Without `overwrite` an existing file is an [`Error::Exists`] (the check and the creation
/// are one system call). With it, the contents go to a temporary file in the same directory
/// first, which then replaces `path`: the old file is either intact or fully replaced, and a
/// replaced key never keeps the old file's (possibly wider) mode.
pub(crate) fn write_file(
    path: &Path,
    contents: &[u8],
    mode: u32,
    overwrite: bool,
) -> Result<(), Error> {
    if !overwrite {
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(mode)
            .open(path)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => Error::Exists {
                    path: path.to_owned(),
                    more: 0,
                },
                _ => Error::io("creating", path)(e),
            })?;
        return fill(file, path, contents, mode);
    }
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&tmp)
        .map_err(Error::io("creating", &tmp))
        .and_then(|file| fill(file, &tmp, contents, mode))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(Error::io("replacing", path)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn fill(mut file: std::fs::File, path: &Path, contents: &[u8], mode: u32) -> Result<(), Error> {
    // The umask may have narrowed the creation mode; set it exactly.
    file.set_permissions(Permissions::from_mode(mode))
        .map_err(Error::io("setting the mode of", path))?;
    file.write_all(contents)
        .and_then(|()| file.sync_all())
        .map_err(Error::io("writing", path))
}

/// `path` as one shell word (single-quoted unless it needs no quoting).
pub(crate) fn shell_word(path: &str) -> String {
    let plain = !path.is_empty()
        && path
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+:,=@%".contains(c));
    if plain {
        path.to_owned()
    } else {
        format!("'{}'", path.replace('\'', r"'\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::MetadataExt as _;

    #[test]
    fn refuses_without_overwrite_and_replaces_with_exact_mode() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("k.pem");
        write_file(&p, b"one", 0o644, false).expect("first write");
        assert!(matches!(
            write_file(&p, b"two", 0o600, false),
            Err(Error::Exists { .. })
        ));
        assert_eq!(std::fs::read(&p).expect("read"), b"one");
        write_file(&p, b"three", 0o600, true).expect("overwrite");
        assert_eq!(std::fs::read(&p).expect("read"), b"three");
        let mode = std::fs::metadata(&p).expect("meta").mode() & 0o777;
        assert_eq!(mode, 0o600);
        // No temporary file left behind.
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 1);
    }

    #[test]
    fn shell_words() {
        assert_eq!(shell_word("/a/b-c.json5"), "/a/b-c.json5");
        assert_eq!(shell_word("my dir/x"), "'my dir/x'");
        assert_eq!(shell_word("it's"), r"'it'\''s'");
    }
}
