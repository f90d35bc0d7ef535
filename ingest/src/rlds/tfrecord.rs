//! TFRecord framing: a streaming reader that checks both CRCs, and the matching writer.
//!
//! Why our own: the format is four fields per record (`docs/formats.md#tfrecord-framing`) and the only Rust crate
//! for it pulls in
//! about a hundred build dependencies. Owning the loop also lets us check every CRC, name the record index and
//! byte offset of a failure, and refuse a hostile length header *before* allocating for it.
//!
//! ```text
//! repeat { u64 LE len; u32 LE masked_crc32c(len bytes); u8[len] data; u32 LE masked_crc32c(data) }
//! masked(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2^32), crc32c = Castagnoli
//! ```

use std::fs::File;
use std::io::{self, BufReader, ErrorKind, Read, Write};
use std::path::{Path, PathBuf};

/// The constant TensorFlow adds to a rotated CRC (`kMaskDelta` in `tensorflow/core/lib/hash/crc32c.h`).
const MASK_DELTA: u32 = 0xa282_ead8;

/// Default cap on one record's length: 1 GiB. Real RLDS episodes are a few MiB (Bridge: 4 views × ~40 JPEGs);
/// anything near the cap is a corrupt or hostile header, not an episode.
pub const DEFAULT_MAX_RECORD_BYTES: u64 = 1 << 30;

/// Bytes of framing around each record's payload (8 length + 4 length CRC + 4 data CRC).
pub const FRAMING_BYTES: u64 = 16;

/// TensorFlow's masked CRC-32C of `data`.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    mask(crc32c::crc32c(data))
}

/// Masks a raw CRC-32C the way TFRecord stores it.
pub fn mask(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// A framing error, naming the file, the record index (0-based) and the byte offset of the record's start.
#[derive(Debug, thiserror::Error)]
pub enum TfRecordError {
    /// Reading the file failed.
    #[error("{path}: record {record} at byte {offset}: read error: {source}")]
    Io {
        /// The tfrecord file.
        path: PathBuf,
        /// Index of the record being read.
        record: u64,
        /// Byte offset of that record's start.
        offset: u64,
        /// The I/O error.
        source: io::Error,
    },
    /// The masked CRC of the 8 length bytes does not match: the framing itself is corrupt, so nothing after
    /// this point can be located.
    #[error(
        "{path}: record {record} at byte {offset}: length CRC mismatch (stored {stored:#010x}, computed {computed:#010x})"
    )]
    LengthCrc {
        /// The tfrecord file.
        path: PathBuf,
        /// Index of the record.
        record: u64,
        /// Byte offset of the record's start.
        offset: u64,
        /// CRC stored in the file.
        stored: u32,
        /// CRC computed from the length bytes.
        computed: u32,
    },
    /// The masked CRC of the payload does not match (the record is corrupt; the next one can still be read).
    #[error(
        "{path}: record {record} at byte {offset}: data CRC mismatch over {len} bytes (stored {stored:#010x}, computed {computed:#010x})"
    )]
    DataCrc {
        /// The tfrecord file.
        path: PathBuf,
        /// Index of the record.
        record: u64,
        /// Byte offset of the record's start.
        offset: u64,
        /// Payload length.
        len: u64,
        /// CRC stored in the file.
        stored: u32,
        /// CRC computed from the payload.
        computed: u32,
    },
    /// The file ends inside a record.
    #[error(
        "{path}: record {record} at byte {offset}: truncated in the {part} (needed {needed} bytes, found {found})"
    )]
    Truncated {
        /// The tfrecord file.
        path: PathBuf,
        /// Index of the record.
        record: u64,
        /// Byte offset of the record's start.
        offset: u64,
        /// Which field was cut: `length`, `length CRC`, `data` or `data CRC`.
        part: &'static str,
        /// Bytes that field needs.
        needed: u64,
        /// Bytes that were there.
        found: u64,
    },
    /// The length header claims more bytes than the file holds or than the configured cap allows.
    #[error("{path}: record {record} at byte {offset}: absurd record length {len} bytes ({why})")]
    AbsurdLength {
        /// The tfrecord file.
        path: PathBuf,
        /// Index of the record.
        record: u64,
        /// Byte offset of the record's start.
        offset: u64,
        /// The claimed length.
        len: u64,
        /// `the whole file is N bytes` or `above the cap of N bytes`.
        why: String,
    },
}

impl TfRecordError {
    /// Whether reading can go on with the next record (only a payload CRC mismatch leaves the framing intact).
    pub fn is_recoverable(&self) -> bool {
        matches!(self, TfRecordError::DataCrc { .. })
    }

    /// Index of the record the error is about.
    pub fn record(&self) -> u64 {
        match self {
            TfRecordError::Io { record, .. }
            | TfRecordError::LengthCrc { record, .. }
            | TfRecordError::DataCrc { record, .. }
            | TfRecordError::Truncated { record, .. }
            | TfRecordError::AbsurdLength { record, .. } => *record,
        }
    }
}

/// Streaming TFRecord reader: yields one payload per record, checking both CRCs.
///
/// After an unrecoverable error (see [`TfRecordError::is_recoverable`]) the iterator ends.
pub struct TfRecordReader<R> {
    inner: R,
    path: PathBuf,
    record: u64,
    offset: u64,
    /// Bytes left in the input, when known (a file's size minus what was read).
    remaining: Option<u64>,
    /// The input's total size, when known.
    file_size: Option<u64>,
    max_record_bytes: u64,
    done: bool,
}

impl TfRecordReader<BufReader<File>> {
    /// Opens a tfrecord file for streaming (1 MiB buffer; the file is never read whole).
    pub fn open(path: &Path, max_record_bytes: u64) -> Result<Self, TfRecordError> {
        let io_err = |source| TfRecordError::Io {
            path: path.to_path_buf(),
            record: 0,
            offset: 0,
            source,
        };
        let file = File::open(path).map_err(io_err)?;
        let size = file.metadata().map_err(io_err)?.len();
        let mut reader = TfRecordReader::new(
            BufReader::with_capacity(1 << 20, file),
            path,
            max_record_bytes,
        );
        reader.remaining = Some(size);
        reader.file_size = Some(size);
        Ok(reader)
    }
}

impl<R: Read> TfRecordReader<R> {
    /// Wraps any reader; `path` is only used in error messages. The input size is unknown, so a lying length
    /// header is caught by the cap or by the input ending (memory grows only with bytes actually read).
    pub fn new(inner: R, path: &Path, max_record_bytes: u64) -> Self {
        TfRecordReader {
            inner,
            path: path.to_path_buf(),
            record: 0,
            offset: 0,
            remaining: None,
            file_size: None,
            max_record_bytes,
            done: false,
        }
    }

    /// Index of the next record to be read.
    pub fn next_index(&self) -> u64 {
        self.record
    }

    /// Reads the next record: `Ok(None)` at a clean end of input.
    pub fn read_record(&mut self) -> Result<Option<Vec<u8>>, TfRecordError> {
        let start = self.offset;
        let mut header = [0u8; 12];
        let got = self.fill(&mut header, start)?;
        if got == 0 {
            return Ok(None);
        }
        if got < 8 {
            return Err(self.truncated(start, "length", 8, got as u64));
        }
        if got < 12 {
            return Err(self.truncated(start, "length CRC", 4, got as u64 - 8));
        }
        let len_bytes: [u8; 8] = header[..8].try_into().unwrap_or_default();
        let len = u64::from_le_bytes(len_bytes);
        let stored = u32::from_le_bytes(header[8..12].try_into().unwrap_or_default());
        let computed = masked_crc32c(&len_bytes);
        if stored != computed {
            return Err(TfRecordError::LengthCrc {
                path: self.path.clone(),
                record: self.record,
                offset: start,
                stored,
                computed,
            });
        }
        if len > self.max_record_bytes {
            let why = format!("above the cap of {} bytes", self.max_record_bytes);
            return Err(TfRecordError::AbsurdLength {
                path: self.path.clone(),
                record: self.record,
                offset: start,
                len,
                why,
            });
        }
        // For files the size is known: a record longer than the whole file is an absurd header; one longer
        // than what is left is a truncated record. Neither allocates or reads.
        if let (Some(left), Some(size)) = (self.remaining, self.file_size) {
            if len > size {
                let why = format!("the whole file is {size} bytes");
                return Err(TfRecordError::AbsurdLength {
                    path: self.path.clone(),
                    record: self.record,
                    offset: start,
                    len,
                    why,
                });
            }
            if len > left {
                return Err(self.truncated(start, "data", len, left));
            }
        }
        // The length is below the cap and (for files) within what is left, so this allocation is bounded by
        // the input; for unknown-size inputs `take` grows the buffer only as bytes arrive.
        let capacity = if self.file_size.is_some() {
            len
        } else {
            len.min(1 << 20)
        };
        let mut data = Vec::with_capacity(capacity as usize);
        let read = (&mut self.inner)
            .take(len)
            .read_to_end(&mut data)
            .map_err(|source| TfRecordError::Io {
                path: self.path.clone(),
                record: self.record,
                offset: start,
                source,
            })?;
        self.advance(read as u64);
        if (read as u64) < len {
            return Err(self.truncated(start, "data", len, read as u64));
        }
        let mut crc = [0u8; 4];
        let got = self.fill(&mut crc, start)?;
        if got < 4 {
            return Err(self.truncated(start, "data CRC", 4, got as u64));
        }
        let stored = u32::from_le_bytes(crc);
        let computed = masked_crc32c(&data);
        let record = self.record;
        self.record += 1;
        if stored != computed {
            return Err(TfRecordError::DataCrc {
                path: self.path.clone(),
                record,
                offset: start,
                len,
                stored,
                computed,
            });
        }
        Ok(Some(data))
    }

    /// Reads as many bytes of `buf` as the input has; returns how many.
    fn fill(&mut self, buf: &mut [u8], start: u64) -> Result<usize, TfRecordError> {
        let mut got = 0;
        while got < buf.len() {
            match self.inner.read(&mut buf[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(TfRecordError::Io {
                        path: self.path.clone(),
                        record: self.record,
                        offset: start,
                        source,
                    });
                }
            }
        }
        self.advance(got as u64);
        Ok(got)
    }

    fn advance(&mut self, n: u64) {
        self.offset += n;
        if let Some(r) = self.remaining.as_mut() {
            *r = r.saturating_sub(n);
        }
    }

    fn truncated(&self, offset: u64, part: &'static str, needed: u64, found: u64) -> TfRecordError {
        TfRecordError::Truncated {
            path: self.path.clone(),
            record: self.record,
            offset,
            part,
            needed,
            found,
        }
    }
}

impl<R: Read> Iterator for TfRecordReader<R> {
    type Item = Result<Vec<u8>, TfRecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.read_record() {
            Ok(Some(data)) => Some(Ok(data)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = !e.is_recoverable();
                Some(Err(e))
            }
        }
    }
}

/// Writes `data` as one framed record.
pub fn write_record<W: Write>(out: &mut W, data: &[u8]) -> io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    out.write_all(&len)?;
    out.write_all(&masked_crc32c(&len).to_le_bytes())?;
    out.write_all(data)?;
    out.write_all(&masked_crc32c(data).to_le_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_vectors() {
        // RFC 3720 B.4 / the standard check value: crc32c("123456789") = 0xE3069283.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // masked = ror(c, 15) + 0xa282ead8: ror(0xE3069283, 15) = 0x2507C60D; + 0xA282EAD8 = 0xC78AB0E5.
        assert_eq!(mask(0xE306_9283), 0xC78A_B0E5);
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
        // The empty record's data CRC: crc32c("") = 0, masked = 0xa282ead8.
        assert_eq!(masked_crc32c(b""), MASK_DELTA);
    }

    #[test]
    fn round_trip_in_memory() {
        let mut buf = Vec::new();
        for payload in [&b"abc"[..], b"", b"0123456789"] {
            write_record(&mut buf, payload).unwrap();
        }
        assert_eq!(buf.len(), 3 * 16 + 13);
        let records: Vec<Vec<u8>> = TfRecordReader::new(&buf[..], Path::new("mem"), 1 << 20)
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(
            records,
            vec![b"abc".to_vec(), vec![], b"0123456789".to_vec()]
        );
    }

    #[test]
    fn unknown_size_input_with_huge_header_is_truncated_not_allocated() {
        // A 2^40-byte claim on a non-file reader: the cap refuses it before any read.
        let len = (1u64 << 40).to_le_bytes();
        let mut buf = len.to_vec();
        buf.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        let err = TfRecordReader::new(&buf[..], Path::new("mem"), DEFAULT_MAX_RECORD_BYTES)
            .read_record()
            .unwrap_err();
        assert!(
            matches!(
                err,
                TfRecordError::AbsurdLength {
                    record: 0,
                    offset: 0,
                    ..
                }
            ),
            "{err}"
        );
        // Below the cap, the reader reads what is there and reports truncation.
        let len = 1000u64.to_le_bytes();
        let mut buf = len.to_vec();
        buf.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        buf.extend_from_slice(&[7u8; 10]);
        let err = TfRecordReader::new(&buf[..], Path::new("mem"), DEFAULT_MAX_RECORD_BYTES)
            .read_record()
            .unwrap_err();
        assert!(
            matches!(
                err,
                TfRecordError::Truncated {
                    part: "data",
                    needed: 1000,
                    found: 10,
                    ..
                }
            ),
            "{err}"
        );
    }
}
