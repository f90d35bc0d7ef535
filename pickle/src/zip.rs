//! Just enough ZIP to read `torch.save` archives: the (ZIP64) end-of-central-directory record, the central
//! directory, and each member's payload offset taken from its *local* header (`30 + name_len + extra_len`),
//! because torch pads payloads to 64-byte alignment with a local-only extra field. Only stored (uncompressed)
//! members can be read, which is all `torch.save` writes. Offsets and sizes are u64 throughout: a released
//! checkpoint is several GB.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

/// Why the archive could not be indexed or read.
#[derive(Debug, thiserror::Error)]
pub enum ZipError {
    /// An I/O error.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The structure is not a valid ZIP.
    #[error("not a valid zip archive: {0}")]
    Format(String),
    /// A member uses compression.
    #[error(
        "zip member {name} uses compression method {method}; only stored (0) members are supported"
    )]
    Compressed {
        /// Member name.
        name: String,
        /// Compression method.
        method: u16,
    },
}

/// One member of the archive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZipEntry {
    /// Full member name (`model-1/data/0`).
    pub name: String,
    /// Compression method (0 = stored).
    pub method: u16,
    /// Payload size in the archive.
    pub compressed_size: u64,
    /// Uncompressed size.
    pub size: u64,
    /// Absolute file offset of the payload.
    pub data_offset: u64,
}

/// The member table of an archive.
#[derive(Debug, Clone)]
pub struct ZipIndex {
    /// Members in central-directory order.
    pub entries: Vec<ZipEntry>,
    /// Length of the archive file.
    pub file_len: u64,
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn le64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

fn read_at(f: &mut File, off: u64, len: usize) -> Result<Vec<u8>, ZipError> {
    f.seek(SeekFrom::Start(off))?;
    let mut buf = vec![0u8; len];
    f.read_exact(&mut buf)?;
    Ok(buf)
}

fn bad(msg: impl Into<String>) -> ZipError {
    ZipError::Format(msg.into())
}

impl ZipIndex {
    /// Reads the central directory of `f` and every member's local header.
    pub fn read(f: &mut File) -> Result<ZipIndex, ZipError> {
        let file_len = f.metadata()?.len();
        if file_len < 22 {
            return Err(bad(format!(
                "{file_len} bytes is too short for an end-of-central-directory record"
            )));
        }
        let tail_len = file_len.min(22 + 65535) as usize;
        let tail_off = file_len - tail_len as u64;
        let tail = read_at(f, tail_off, tail_len)?;
        let eocd = (0..=tail_len - 22)
            .rev()
            .find(|&i| {
                le32(&tail, i) == 0x0605_4b50 && i + 22 + le16(&tail, i + 20) as usize == tail_len
            })
            .ok_or_else(|| bad("no end-of-central-directory record"))?;
        let mut count = u64::from(le16(&tail, eocd + 10));
        let mut cd_size = u64::from(le32(&tail, eocd + 12));
        let mut cd_off = u64::from(le32(&tail, eocd + 16));
        let eocd_abs = tail_off + eocd as u64;
        // ZIP64 locator sits right before the classic record.
        if eocd_abs >= 20 {
            let loc = read_at(f, eocd_abs - 20, 20)?;
            if le32(&loc, 0) == 0x0706_4b50 {
                let rec_off = le64(&loc, 8);
                if rec_off.checked_add(56).is_none_or(|e| e > file_len) {
                    return Err(bad(format!(
                        "ZIP64 end record offset {rec_off} beyond the file"
                    )));
                }
                let rec = read_at(f, rec_off, 56)?;
                if le32(&rec, 0) != 0x0606_4b50 {
                    return Err(bad("bad ZIP64 end-of-central-directory signature"));
                }
                count = le64(&rec, 32);
                cd_size = le64(&rec, 40);
                cd_off = le64(&rec, 48);
            }
        }
        if cd_off.checked_add(cd_size).is_none_or(|e| e > file_len) {
            return Err(bad(format!(
                "central directory ({cd_size} bytes at {cd_off}) beyond the file ({file_len})"
            )));
        }
        if count > cd_size / 46 {
            return Err(bad(format!(
                "{count} entries cannot fit in a {cd_size}-byte central directory"
            )));
        }
        let cd = read_at(f, cd_off, cd_size as usize)?;
        let mut entries = Vec::with_capacity(count as usize);
        let mut p = 0usize;
        for n in 0..count {
            if p + 46 > cd.len() || le32(&cd, p) != 0x0201_4b50 {
                return Err(bad(format!("central directory entry {n} is malformed")));
            }
            let method = le16(&cd, p + 10);
            let mut csize = u64::from(le32(&cd, p + 20));
            let mut usize_ = u64::from(le32(&cd, p + 24));
            let name_len = le16(&cd, p + 28) as usize;
            let extra_len = le16(&cd, p + 30) as usize;
            let comment_len = le16(&cd, p + 32) as usize;
            let mut local = u64::from(le32(&cd, p + 42));
            let end = p + 46 + name_len + extra_len + comment_len;
            if end > cd.len() {
                return Err(bad(format!(
                    "central directory entry {n} runs past the directory"
                )));
            }
            let name = String::from_utf8_lossy(&cd[p + 46..p + 46 + name_len]).into_owned();
            // ZIP64 extended information: the saturated 32-bit fields, in this order.
            let mut e = &cd[p + 46 + name_len..p + 46 + name_len + extra_len];
            while e.len() >= 4 {
                let (id, len) = (le16(e, 0), le16(e, 2) as usize);
                if 4 + len > e.len() {
                    break;
                }
                if id == 0x0001 {
                    let mut z = &e[4..4 + len];
                    for field in [&mut usize_, &mut csize, &mut local] {
                        if *field == 0xFFFF_FFFF && z.len() >= 8 {
                            *field = le64(z, 0);
                            z = &z[8..];
                        }
                    }
                }
                e = &e[4 + len..];
            }
            entries.push((name, method, csize, usize_, local));
            p = end;
        }
        let mut out = Vec::with_capacity(entries.len());
        for (name, method, compressed_size, size, local) in entries {
            if local.checked_add(30).is_none_or(|e| e > file_len) {
                return Err(bad(format!(
                    "local header of {name} at {local} beyond the file"
                )));
            }
            let h = read_at(f, local, 30)?;
            if le32(&h, 0) != 0x0403_4b50 {
                return Err(bad(format!(
                    "bad local header signature for {name} at {local}"
                )));
            }
            let data_offset = local + 30 + u64::from(le16(&h, 26)) + u64::from(le16(&h, 28));
            if data_offset
                .checked_add(compressed_size)
                .is_none_or(|e| e > file_len)
            {
                return Err(bad(format!(
                    "payload of {name} ({compressed_size} bytes at {data_offset}) beyond the file"
                )));
            }
            out.push(ZipEntry {
                name,
                method,
                compressed_size,
                size,
                data_offset,
            });
        }
        Ok(ZipIndex {
            entries: out,
            file_len,
        })
    }

    /// The member called `name`.
    pub fn get(&self, name: &str) -> Option<&ZipEntry> {
        self.entries.iter().find(|e| e.name == name)
    }
}

/// Reads `len` bytes at `offset` within a stored member's payload.
pub fn read_member_range(
    f: &mut File,
    e: &ZipEntry,
    offset: u64,
    len: u64,
) -> Result<Vec<u8>, ZipError> {
    if e.method != 0 {
        return Err(ZipError::Compressed {
            name: e.name.clone(),
            method: e.method,
        });
    }
    if e.size != e.compressed_size {
        return Err(bad(format!(
            "stored member {} has size {} but {} bytes in the archive",
            e.name, e.size, e.compressed_size
        )));
    }
    if offset.checked_add(len).is_none_or(|end| end > e.size) {
        return Err(bad(format!(
            "read of {len} bytes at {offset} runs past member {} ({} bytes)",
            e.name, e.size
        )));
    }
    let len = usize::try_from(len).map_err(|_| bad("read too large for this platform"))?;
    read_at(f, e.data_offset + offset, len)
}
