//! The one error type of the pickle machine: each variant names the opcode and byte offset that failed, so a
//! rejected file can be reported precisely (and a hostile one recognised as such).

use crate::array::ArrayError;

/// Why a pickle could not be read. Offsets are byte offsets of the opcode in the pickle stream.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PickleError {
    /// An opcode's argument runs past the end of the input (e.g. a header claiming a 10^9-byte string).
    #[error(
        "pickle truncated: {opcode} at byte {offset} needs {needed} bytes but only {available} remain"
    )]
    Truncated {
        /// The opcode.
        opcode: &'static str,
        /// Byte offset of the opcode.
        offset: usize,
        /// Bytes the opcode claims.
        needed: u64,
        /// Bytes left in the input.
        available: usize,
    },
    /// A byte that is not a pickle opcode.
    #[error("unknown pickle opcode 0x{opcode:02x} at byte {offset}")]
    UnknownOpcode {
        /// The byte.
        opcode: u8,
        /// Its offset.
        offset: usize,
    },
    /// A valid opcode this reader deliberately does not support.
    #[error("unsupported pickle opcode {opcode} at byte {offset}: {reason}")]
    Unsupported {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
        /// Why.
        reason: &'static str,
    },
    /// An opcode needed more stack items than there were.
    #[error("pickle stack underflow: {opcode} at byte {offset}")]
    StackUnderflow {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
    },
    /// An opcode that collects items up to a MARK found none.
    #[error("{opcode} at byte {offset} found no MARK on the stack")]
    NoMark {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
    },
    /// A MARK was where a value was expected.
    #[error("{opcode} at byte {offset} found a MARK where it expected a value")]
    UnexpectedMark {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
    },
    /// A memo read of a slot that was never written.
    #[error("{opcode} at byte {offset} reads memo slot {index}, which was never written")]
    MissingMemo {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
        /// The slot.
        index: u64,
    },
    /// One of the [`crate::Limits`] was exceeded.
    #[error("pickle exceeds the {what} limit of {limit} (at byte {offset})")]
    Limit {
        /// Which limit.
        what: &'static str,
        /// Its value.
        limit: usize,
        /// Where (0 when exceeded while building the result).
        offset: usize,
    },
    /// An operand had the wrong type.
    #[error("{opcode} at byte {offset} expected {expected}, found {found}")]
    Type {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
        /// What it needed.
        expected: &'static str,
        /// What it got.
        found: &'static str,
    },
    /// A malformed argument (bad UTF-8, unparsable number, negative length, ...).
    #[error("{opcode} at byte {offset}: invalid {what}")]
    Invalid {
        /// The opcode.
        opcode: &'static str,
        /// Its offset.
        offset: usize,
        /// What was wrong.
        what: String,
    },
    /// An interpreted global (numpy, torch, ...) got arguments it cannot mean.
    #[error("{global} called at byte {offset} with bad arguments: {reason}")]
    BadGlobalArgs {
        /// `module.name`.
        global: String,
        /// Offset of the REDUCE/BUILD.
        offset: usize,
        /// What was wrong.
        reason: String,
    },
    /// A numpy array whose payload does not match its shape and dtype.
    #[error("numpy array built at byte {offset}: {source}")]
    Array {
        /// Offset of the BUILD.
        offset: usize,
        /// The mismatch.
        source: ArrayError,
    },
    /// The input ended before STOP.
    #[error("pickle ended at byte {offset} without a STOP opcode")]
    NoStop {
        /// Length of the input.
        offset: usize,
    },
    /// A container that contains itself (cannot become a tree).
    #[error("pickle holds a recursive structure (a container that contains itself)")]
    Recursive,
}
