//! The checksums a host lists for its files (the hub's LFS sha256, git's blob sha1 for files
//! kept in git), and the same digest of a file on disk.

use anyhow::{Context, Result};
use std::io::Read;
use std::path::Path;

/// A checksum the host gives for a file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Checksum {
    /// An LFS file's sha256 (the hub's `lfs.oid`).
    Sha256(String),
    /// Git's blob id: sha1 of `blob <len>\0` then the bytes (the hub's `oid` for a file kept
    /// in git itself, e.g. Minari's `metadata.json`).
    GitBlobSha1(String),
}

impl Checksum {
    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Checksum::Sha256(_) => "sha256",
            Checksum::GitBlobSha1(_) => "git blob sha1",
        }
    }

    pub(crate) fn expected(&self) -> &str {
        match self {
            Checksum::Sha256(h) | Checksum::GitBlobSha1(h) => h,
        }
    }

    /// The same digest of the file at `path`, in lower-case hex.
    fn digest_of(&self, path: &Path) -> Result<String> {
        use sha1::Digest as _;
        let mut file = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let mut buf = vec![0u8; 1 << 20];
        let mut feed = |update: &mut dyn FnMut(&[u8])| -> Result<()> {
            loop {
                let n = file
                    .read(&mut buf)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                if n == 0 {
                    return Ok(());
                }
                update(&buf[..n]);
            }
        };
        Ok(match self {
            Checksum::Sha256(_) => {
                let mut h = sha2::Sha256::new();
                feed(&mut |b| h.update(b))?;
                hex(&h.finalize())
            }
            Checksum::GitBlobSha1(_) => {
                let len = std::fs::metadata(path)?.len();
                let mut h = sha1::Sha1::new();
                h.update(format!("blob {len}\0").as_bytes());
                feed(&mut |b| h.update(b))?;
                hex(&h.finalize())
            }
        })
    }

    /// `None` when the file at `path` has this checksum, else the digest it has.
    pub fn mismatch(&self, path: &Path) -> Result<Option<String>> {
        let got = self.digest_of(path)?;
        Ok((!got.eq_ignore_ascii_case(self.expected())).then_some(got))
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksums_are_sha256_and_gits_blob_id() {
        let dir = std::env::temp_dir().join(format!("vbpr-sum-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("hello");
        std::fs::write(&f, b"hello\n").unwrap();
        // `printf 'hello\n' | sha256sum` and `git hash-object`.
        let sha = Checksum::Sha256(
            "5891b5b522d5df086d0ff0b110fbd9d21bb4fc7163af34d08286a2e846f6be03".into(),
        );
        let blob = Checksum::GitBlobSha1("ce013625030ba8dba906f756967f9e9ca394464a".into());
        assert_eq!(sha.mismatch(&f).unwrap(), None);
        assert_eq!(blob.mismatch(&f).unwrap(), None);
        std::fs::write(&f, b"hellO\n").unwrap();
        assert!(sha.mismatch(&f).unwrap().is_some());
        assert!(blob.mismatch(&f).unwrap().is_some());
        std::fs::remove_dir_all(&dir).ok();
    }
}
