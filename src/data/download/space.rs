//! Room for a download, checked before its first byte: what the listing says is still to come
//! (each file's listed size less what its `.part` or final copy already holds) against the
//! space free to this user on the destination's filesystem. A full disk half way through a
//! 30 GB dataset is the failure this spares: the error gives both numbers up front.

use super::RemoteFile;
use anyhow::{bail, Result};
use std::path::Path;

/// Bytes the files still need, by the sizes their hosts listed (a file with no listed size
/// counts nothing: the check is a lower bound then).
pub fn bytes_to_come(files: &[RemoteFile]) -> u64 {
    files
        .iter()
        .filter_map(|f| {
            let size = f.size?;
            if f.dest.is_file() {
                // There already; `fetch` judges it (complete, or fetched again beside it).
                return Some(0);
            }
            let part = super::part_path(&f.dest);
            let have = std::fs::metadata(part).map(|m| m.len()).unwrap_or(0);
            Some(size.saturating_sub(have))
        })
        .sum()
}

/// Bytes free to an unprivileged writer on the filesystem holding `path` (its nearest existing
/// ancestor), or None when it cannot be asked.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let existing = path.ancestors().find(|p| p.exists())?;
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs fills a struct this function owns from a NUL-terminated path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    #[allow(clippy::unnecessary_cast)]
    Some((st.f_bavail as u64).saturating_mul(st.f_frsize as u64))
}

/// Refuse a download whose listed bytes to come exceed the free space where they go.
pub fn check_room(files: &[RemoteFile]) -> Result<()> {
    let Some(first) = files.first() else {
        return Ok(());
    };
    let need = bytes_to_come(files);
    let Some(free) = free_bytes(&first.dest) else {
        return Ok(());
    };
    if need > free {
        let gb = |b: u64| b as f64 / 1e9;
        let dir = first.dest.parent().unwrap_or(&first.dest);
        bail!(
            "{}: the download needs {need} more bytes ({:.2} GB) and its filesystem has {free} \
             free ({:.2} GB); free some space or pass --data-dir on another disk",
            dir.display(),
            gb(need),
            gb(free)
        );
    }
    Ok(())
}
