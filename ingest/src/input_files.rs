//! Reading input files and folders so that nothing odd in an input tree is read blindly or passed over in silence.
//!
//! Why one place: every reader lists folders and reads frame files, and each of these can meet something that
//! is not what the layout promises: a FIFO (reading it blocks forever), a link to `/dev/zero` (reading it never
//! ends), a zero-byte frame, or a symbolic link that leads outside the input folder (an ingest of `data/` must not
//! read `/etc`). [`read_input_file`] and [`check_input_entry`] refuse each with a message naming what it is;
//! readers turn the message into a reject or a note for the path.

use std::io::Read;
use std::path::{Path, PathBuf};

/// Why an entry of an input tree is not read.
#[derive(Debug, thiserror::Error)]
pub enum InputFileError {
    /// A symbolic link whose target is not inside the input folder.
    #[error("not followed: a symbolic link that leads outside the input folder (to {})", .0.display())]
    Outside(PathBuf),
    /// A FIFO, device, socket or folder where a file was expected.
    #[error("not a regular file ({0}); not read")]
    NotRegular(&'static str),
    /// A regular file of zero bytes.
    #[error("empty file (0 bytes)")]
    Empty,
    /// The operating system refused.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// What kind of non-regular entry `t` is, for messages.
pub fn kind_name(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_symlink() {
        "a symbolic link"
    } else {
        "not a file"
    }
}

/// When `path` (below `root`) is a symbolic link whose target is not inside `root`: the target. `None` for
/// entries that are not links, links that resolve inside `root`, and dangling links (reading those fails on its
/// own). Only `path` itself is looked at: the readers refuse folders that link outside while they list them.
pub fn link_outside(path: &Path, root: &Path) -> Option<PathBuf> {
    if !std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
        return None;
    }
    let target = std::fs::canonicalize(path).ok()?;
    let base = std::fs::canonicalize(root).unwrap_or_else(|_| root.to_path_buf());
    (!target.starts_with(&base)).then_some(target)
}

/// Checks, without reading it, that `path` (below `root`) is a regular file inside `root` with some bytes.
pub fn check_input_file(path: &Path, root: &Path) -> Result<u64, InputFileError> {
    if let Some(target) = link_outside(path, root) {
        return Err(InputFileError::Outside(target));
    }
    let m = std::fs::metadata(path)?;
    if !m.file_type().is_file() {
        return Err(InputFileError::NotRegular(kind_name(m.file_type())));
    }
    if m.len() == 0 {
        return Err(InputFileError::Empty);
    }
    Ok(m.len())
}

/// Reads the file at `path` (below `root`): refuses links leading outside `root`, anything but a regular file
/// (opened without blocking, so a FIFO is refused instead of waited on) and zero-byte files.
pub fn read_input_file(path: &Path, root: &Path) -> Result<Vec<u8>, InputFileError> {
    if let Some(target) = link_outside(path, root) {
        return Err(InputFileError::Outside(target));
    }
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.custom_flags(libc::O_NONBLOCK);
    }
    let mut f = opts.open(path)?;
    let m = f.metadata()?;
    if !m.file_type().is_file() {
        return Err(InputFileError::NotRegular(kind_name(m.file_type())));
    }
    if m.len() == 0 {
        return Err(InputFileError::Empty);
    }
    let mut bytes = Vec::with_capacity(m.len() as usize);
    f.read_to_end(&mut bytes)?;
    if bytes.is_empty() {
        return Err(InputFileError::Empty);
    }
    Ok(bytes)
}

/// The first gap or repeat in sorted frame numbers, as a message naming the files around it; `name(i)` is the file
/// name of the `i`-th number.
pub fn sequence_gap(numbers: &[u64], name: &dyn Fn(usize) -> String) -> Option<String> {
    numbers.windows(2).enumerate().find_map(|(i, w)| {
        if w[1] == w[0] {
            Some(format!(
                "two frame files have number {}: {} and {}",
                w[0],
                name(i),
                name(i + 1)
            ))
        } else if w[1] != w[0] + 1 {
            let missing = if w[1] == w[0] + 2 {
                format!("frame {} is missing", w[0] + 1)
            } else {
                format!("frames {}..={} are missing", w[0] + 1, w[1] - 1)
            };
            Some(format!(
                "gap in the frame sequence: {missing} (between {} and {})",
                name(i),
                name(i + 1)
            ))
        } else {
            None
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    #[test]
    fn fifos_devices_empty_files_and_outside_links_are_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("in");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(root.join("ok.png"), b"x").unwrap();
        std::fs::write(root.join("empty.png"), b"").unwrap();
        std::os::unix::fs::symlink("/dev/zero", root.join("zero.png")).unwrap();
        std::os::unix::fs::symlink(root.join("ok.png"), root.join("inside.png")).unwrap();
        let fifo = root.join("fifo.png");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        assert_eq!(read_input_file(&root.join("ok.png"), &root).unwrap(), b"x");
        assert_eq!(
            read_input_file(&root.join("inside.png"), &root).unwrap(),
            b"x"
        );
        let err = |n: &str| {
            read_input_file(&root.join(n), &root)
                .unwrap_err()
                .to_string()
        };
        assert!(
            err("empty.png").contains("empty file"),
            "{}",
            err("empty.png")
        );
        assert!(err("fifo.png").contains("FIFO"), "{}", err("fifo.png"));
        assert!(err("zero.png").contains("outside the input folder"));
        // The same device reached from a root that contains it is still not a file.
        let dev = read_input_file(Path::new("/dev/zero"), Path::new("/dev")).unwrap_err();
        assert!(dev.to_string().contains("character device"), "{dev}");
    }

    #[test]
    fn gaps_and_repeats_are_named() {
        let name = |i: usize| format!("f{i}");
        assert_eq!(sequence_gap(&[0, 1, 2], &name), None);
        let gap = sequence_gap(&[0, 1, 3], &name).unwrap();
        assert!(
            gap.contains("frame 2 is missing") && gap.contains("f1 and f2"),
            "{gap}"
        );
        assert!(
            sequence_gap(&[0, 4], &name)
                .unwrap()
                .contains("frames 1..=3")
        );
        assert!(
            sequence_gap(&[1, 1], &name)
                .unwrap()
                .contains("two frame files")
        );
    }
}
