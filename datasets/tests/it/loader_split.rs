//! Loader restricted to a subset of videos (training / held-out splits) and deterministic evaluation clips.

use crate::loader_support;

use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{BatchBuilder, Cursor, LoaderConfig};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::schema::Codec;
use avdc_datasets::transform::{Preprocess, Size};
use loader_support::standard;

fn config(videos: Option<Vec<usize>>, random_draws: bool) -> LoaderConfig {
    let pre = Preprocess {
        center_crop: Some(Size::new(32, 24)),
        random_crop: Some(Size::new(16, 16)),
        ..Preprocess::default()
    };
    LoaderConfig {
        seed: 3,
        epochs: Some(1),
        videos,
        random_draws,
        shuffle: true,
        ..LoaderConfig::new(Sampler::Adaptive { frames: 4 }, pre, 1)
    }
}

#[test]
fn a_video_subset_is_all_the_loader_ever_reads() {
    let (_d, path) = standard(Codec::Png);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    let n = ds.len();
    assert!(n >= 3, "the standard fixture has {n} videos");
    let subset = vec![0, n - 1];
    let mut b = BatchBuilder::new(ds.clone(), &config(Some(subset.clone()), true)).unwrap();
    // One item per video per epoch (adaptive): exactly the two chosen videos, each once.
    assert_eq!(b.epoch_len(), 2);
    let mut seen = Vec::new();
    let mut cursor = Cursor::default();
    while let Some(batch) = b.batch(cursor).unwrap() {
        if batch.cursor.epoch > 0 {
            break;
        }
        seen.extend(batch.samples.iter().map(|s| s.video));
        // Tasks and task ids follow the global video index.
        for (s, t) in batch.samples.iter().zip(&batch.tasks) {
            assert_eq!(t, &ds.metas()[s.video].task);
        }
        cursor = batch.next;
    }
    seen.sort();
    assert_eq!(seen, subset);
    // Out-of-range and empty subsets are refused, naming the key.
    let e = BatchBuilder::new(ds.clone(), &config(Some(vec![n]), true)).unwrap_err();
    assert!(e.to_string().contains("videos"), "{e}");
    assert!(BatchBuilder::new(ds, &config(Some(vec![]), true)).is_err());
}

#[test]
fn without_random_draws_clips_start_at_frame_0_with_the_centred_crop() {
    let (_d, path) = standard(Codec::Png);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    let mut b = BatchBuilder::new(ds.clone(), &config(None, false)).unwrap();
    let batch = b.batch(Cursor::default()).unwrap().unwrap();
    for s in &batch.samples {
        assert_eq!(s.start, 0);
        assert_eq!(s.indices[0], 0);
        assert_eq!(*s.indices.last().unwrap(), s.length - 1);
        // 40x30 frame, centre 32x24 at (4, 3), then the centred 16x16 inside it: (4 + 8, 3 + 4).
        assert_eq!(s.crop, (12, 7));
    }
    // Truncation keeps the first samples and consistent shapes.
    let mut cfg = config(None, false);
    cfg.batch_size = 3;
    let mut b = BatchBuilder::new(ds, &cfg).unwrap();
    let full = b.batch(Cursor::default()).unwrap().unwrap();
    let first = full.samples[0].clone();
    let cut = full.truncate(1);
    assert_eq!(cut.len(), 1);
    assert_eq!(cut.x_shape[0], 1);
    assert_eq!(cut.x.len(), cut.x_shape.iter().product::<usize>());
    assert_eq!(cut.x_cond.len(), cut.x_cond_shape.iter().product::<usize>());
    assert_eq!(cut.samples[0], first);
}
