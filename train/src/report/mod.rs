//! Things a person looks at rather than reads: line plots with error bars (PNG + SVG) and video strips / GIFs.
//!
//! Kept dependency-light on purpose (the `image` crate that the loader already uses, and an 8×8 bitmap font):
//! plots are simple enough that a plotting library's build cost is not worth it.

pub mod media;
pub mod plot;

pub use media::{Video, write_gif, write_strip};
pub use plot::{Plot, Series};
