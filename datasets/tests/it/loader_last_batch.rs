//! What a step does at the end of an epoch (`LastBatch`): `carry` fills every batch from the next epoch's
//! order, `short` and `drop` give exactly the batches the loader gave before `carry` existed (the expected
//! values below were recorded from that loader), and every mode resumes exactly from a saved cursor.

use crate::loader_support;

use std::collections::BTreeMap;
use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{
    Batch, BatchBuilder, Cursor, LastBatch, Loader, LoaderConfig, LoaderError, SampleSpec, Split,
};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::schema::Codec;
use avdc_datasets::transform::{Preprocess, Size};
use loader_support::{H, W, avdc, record, standard, write_dataset};

/// One batch as `cursor>next: e.p.i.v.s.x.y ...` (epoch, position, item, video, start, crop corner of each
/// sample): everything a sample's spec is made of besides what follows from its video and start.
fn line(b: &Batch) -> String {
    let specs: Vec<String> = b
        .samples
        .iter()
        .map(|s| {
            format!(
                "{}.{}.{}.{}.{}.{}.{}",
                s.epoch, s.position, s.item, s.video, s.start, s.crop.0, s.crop.1
            )
        })
        .collect();
    format!(
        "{}.{}>{}.{}: {}",
        b.cursor.epoch,
        b.cursor.position,
        b.next.epoch,
        b.next.position,
        specs.join(" ")
    )
}

fn cfg(sampler: Sampler, batch: usize, epochs: Option<u64>, seed: u64) -> LoaderConfig {
    let pre = Preprocess {
        random_crop: Some(Size::new(16, 16)),
        ..Preprocess::default()
    };
    LoaderConfig {
        seed,
        epochs,
        ..LoaderConfig::new(sampler, pre, batch)
    }
}

fn with(c: &LoaderConfig, last_batch: LastBatch, rank: usize) -> LoaderConfig {
    LoaderConfig {
        last_batch,
        rank,
        ..c.clone()
    }
}

fn run(ds: &Arc<Dataset>, c: &LoaderConfig, start: Cursor) -> Vec<Batch> {
    Loader::new(ds.clone(), c, start)
        .unwrap()
        .map(|b| b.unwrap())
        .collect()
}

/// The first `n` batches from `start` (for loaders without an end epoch).
fn take(ds: &Arc<Dataset>, c: &LoaderConfig, start: Cursor, n: usize) -> Vec<Batch> {
    Loader::new(ds.clone(), c, start)
        .unwrap()
        .take(n)
        .map(|b| b.unwrap())
        .collect()
}

fn six() -> (tempfile::TempDir, Arc<Dataset>) {
    let (dir, path) = standard(Codec::Raw);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    (dir, ds)
}

/// Nine videos of different lengths: the demo's case (nine training videos, one clip each per epoch).
fn nine() -> (tempfile::TempDir, Arc<Dataset>) {
    let dir = tempfile::tempdir().unwrap();
    let recs: Vec<_> = [5, 1, 12, 7, 3, 20, 9, 15, 8]
        .iter()
        .enumerate()
        .map(|(v, &len)| record(v, len, W, H, Codec::Raw))
        .collect();
    write_dataset(dir.path(), &recs, Codec::Raw, 40_000);
    let ds = Arc::new(Dataset::open(dir.path()).unwrap());
    (dir, ds)
}

fn nine_b8(epochs: Option<u64>) -> LoaderConfig {
    cfg(Sampler::Adaptive { frames: 8 }, 8, epochs, 3)
}

fn specs(batches: &[Batch]) -> Vec<SampleSpec> {
    batches.iter().flat_map(|b| b.samples.clone()).collect()
}

fn lines(batches: &[Batch]) -> Vec<String> {
    batches.iter().map(line).collect()
}

#[test]
fn short_and_drop_give_the_batches_of_the_loader_before_carry() {
    let (_d6, ds6) = six();
    let (_d9, ds9) = nine();
    let six_b4 = cfg(Sampler::Adaptive { frames: 8 }, 4, Some(3), 77);
    assert_eq!(
        lines(&run(
            &ds6,
            &with(&six_b4, LastBatch::Short, 0),
            Cursor::default()
        )),
        SIX_B4_SHORT
    );
    assert_eq!(
        lines(&run(
            &ds6,
            &with(&six_b4, LastBatch::Drop, 0),
            Cursor::default()
        )),
        SIX_B4_DROP
    );
    let b5_w3 = LoaderConfig {
        world_size: 3,
        ..cfg(Sampler::Consecutive { frames: 4 }, 5, Some(2), 77)
    };
    let short = [SIX_B5_W3_SHORT_R0, SIX_B5_W3_SHORT_R1, SIX_B5_W3_SHORT_R2];
    let drop = [SIX_B5_W3_DROP_R0, SIX_B5_W3_DROP_R1, SIX_B5_W3_DROP_R2];
    for rank in 0..3 {
        let got = run(
            &ds6,
            &with(&b5_w3, LastBatch::Short, rank),
            Cursor::default(),
        );
        assert_eq!(lines(&got), short[rank], "short, rank {rank}");
        let got = run(
            &ds6,
            &with(&b5_w3, LastBatch::Drop, rank),
            Cursor::default(),
        );
        assert_eq!(lines(&got), drop[rank], "drop, rank {rank}");
    }
    let b2_w4 = LoaderConfig {
        world_size: 4,
        ..cfg(Sampler::Adaptive { frames: 8 }, 2, Some(2), 77)
    };
    let short = [
        SIX_B2_W4_SHORT_R0,
        SIX_B2_W4_SHORT_R1,
        SIX_B2_W4_SHORT_R2,
        SIX_B2_W4_SHORT_R3,
    ];
    for (rank, want) in short.iter().enumerate() {
        let got = run(
            &ds6,
            &with(&b2_w4, LastBatch::Short, rank),
            Cursor::default(),
        );
        assert_eq!(lines(&got), *want, "short, rank {rank}");
        // An epoch of 6 has no full step of 8: `drop` has nothing to load, as before.
        assert!(matches!(
            Loader::new(
                ds6.clone(),
                &with(&b2_w4, LastBatch::Drop, rank),
                Cursor::default()
            ),
            Err(LoaderError::Empty { .. })
        ));
    }
    let b8 = nine_b8(Some(3));
    assert_eq!(
        lines(&run(
            &ds9,
            &with(&b8, LastBatch::Short, 0),
            Cursor::default()
        )),
        NINE_B8_SHORT
    );
    assert_eq!(
        lines(&run(
            &ds9,
            &with(&b8, LastBatch::Drop, 0),
            Cursor::default()
        )),
        NINE_B8_DROP
    );
}

#[test]
fn carry_is_the_default() {
    assert_eq!(avdc::metaworld_loader(8).last_batch, LastBatch::Carry);
    let c: LoaderConfig = serde_json::from_value(serde_json::json!({
        "sampler": {"kind": "adaptive", "frames": 8},
        "preprocess": {},
        "batch_size": 8,
    }))
    .unwrap();
    assert_eq!(c.last_batch, LastBatch::Carry);
    for (m, name) in [
        (LastBatch::Carry, "carry"),
        (LastBatch::Short, "short"),
        (LastBatch::Drop, "drop"),
    ] {
        assert_eq!(serde_json::to_value(m).unwrap(), name);
        assert_eq!(name.parse::<LastBatch>().unwrap(), m);
        assert_eq!(m.to_string(), name);
    }
    assert!("drop_last".parse::<LastBatch>().is_err());
}

/// Nine clips per epoch at batch 8: every batch is full, the concatenated stream visits each epoch's clips
/// once each, in that epoch's order, with that epoch's draws — the same samples as `short`, cut differently.
#[test]
fn carry_fills_every_batch_of_nine_videos_at_batch_eight() {
    let (_d, ds) = nine();
    // 9 batches of 8 = 72 clips = exactly 8 epochs.
    let carry = take(&ds, &nine_b8(None), Cursor::default(), 9);
    assert!(carry.iter().all(|b| b.len() == 8 && b.x_shape[0] == 8));
    assert_eq!(carry[0].next, Cursor::new(0, 8));
    assert_eq!(carry[1].cursor, Cursor::new(0, 8));
    assert_eq!(carry[1].next, Cursor::new(1, 7));
    assert_eq!(carry[8].next, Cursor::new(8, 0));
    // The second batch holds epoch 0's last clip and epoch 1's first seven, each spec naming its epoch.
    let epochs: Vec<u64> = carry[1].samples.iter().map(|s| s.epoch).collect();
    assert_eq!(epochs, [0, 1, 1, 1, 1, 1, 1, 1]);
    let stream = specs(&carry);
    let mut by_epoch: BTreeMap<u64, Vec<&SampleSpec>> = BTreeMap::new();
    for s in &stream {
        by_epoch.entry(s.epoch).or_default().push(s);
    }
    assert_eq!(by_epoch.len(), 8);
    for (e, ss) in &by_epoch {
        let positions: Vec<u64> = ss.iter().map(|s| s.position).collect();
        assert_eq!(positions, (0..9).collect::<Vec<_>>(), "epoch {e}");
        let mut videos: Vec<usize> = ss.iter().map(|s| s.video).collect();
        videos.sort();
        assert_eq!(
            videos,
            (0..9).collect::<Vec<_>>(),
            "epoch {e}: each video once"
        );
    }
    // The same clips as the short loader's, in the same order: 8 epochs of short batches (8, 1) each.
    let short = take(
        &ds,
        &with(&nine_b8(None), LastBatch::Short, 0),
        Cursor::default(),
        16,
    );
    assert_eq!(stream, specs(&short));
    // And the same pixels: each carried sample is decoded at its own epoch's crop.
    let pixels = |bs: &[Batch]| -> Vec<(SampleSpec, Vec<f32>, Vec<f32>)> {
        bs.iter()
            .flat_map(|b| {
                let per_x = b.x.len() / b.len();
                let per_c = b.x_cond.len() / b.len();
                (0..b.len()).map(move |i| {
                    (
                        b.samples[i].clone(),
                        b.x[i * per_x..(i + 1) * per_x].to_vec(),
                        b.x_cond[i * per_c..(i + 1) * per_c].to_vec(),
                    )
                })
            })
            .collect()
    };
    assert!(
        pixels(&carry) == pixels(&short),
        "carried clips decode like the short loader's"
    );
}

#[test]
fn a_step_longer_than_an_epoch_carries_through_several_epochs() {
    let s = Split {
        batch_size: 16,
        rank: 0,
        world_size: 1,
        last_batch: LastBatch::Carry,
        end: None,
    };
    let step = s.step(Cursor::new(0, 0), 6).unwrap();
    let want: Vec<Cursor> = (0..3)
        .flat_map(|e| (0..6).map(move |p| Cursor::new(e, p)))
        .take(16)
        .collect();
    assert_eq!(step.positions, want);
    assert_eq!(step.next, Cursor::new(2, 4));
    let step = s.step(step.next, 6).unwrap();
    assert_eq!(step.positions[..2], [Cursor::new(2, 4), Cursor::new(2, 5)]);
    assert_eq!(step.positions[2], Cursor::new(3, 0));
    // 2 + 6 + 6 + 2: the first two clips of epoch 5 are taken.
    assert_eq!(step.next, Cursor::new(5, 2));
    // On the loader: 6 clips per epoch, batch 16, every batch full and each epoch complete in the stream.
    let (_d, ds) = six();
    let c = cfg(Sampler::Adaptive { frames: 8 }, 16, None, 77);
    let bs = take(&ds, &c, Cursor::default(), 3);
    assert!(bs.iter().all(|b| b.len() == 16));
    let stream = specs(&bs);
    for (i, s) in stream.iter().enumerate() {
        assert_eq!((s.epoch, s.position), (i as u64 / 6, i as u64 % 6));
    }
    assert_eq!(bs[2].next, Cursor::new(8, 0));
}

/// A run that stopped after any of its first steps saved `next`; the loader restarted there gives exactly the
/// batches (specs and pixels) the uninterrupted one gave, in every mode and on every rank.
#[test]
fn resuming_from_every_early_cursor_gives_the_uninterrupted_batches() {
    let (_d, ds) = nine();
    for world in [1, 2] {
        for mode in LastBatch::ALL {
            for rank in 0..world {
                let c = LoaderConfig {
                    world_size: world,
                    ..with(
                        &cfg(Sampler::Adaptive { frames: 8 }, 4, None, 11),
                        mode,
                        rank,
                    )
                };
                let full = take(&ds, &c, Cursor::default(), 10);
                for k in 0..5 {
                    let saved = serde_json::to_string(&full[k].next).unwrap();
                    let cursor: Cursor = serde_json::from_str(&saved).unwrap();
                    let resumed = take(&ds, &c, cursor, 5);
                    assert_eq!(
                        specs(&resumed),
                        specs(&full[k + 1..k + 6]),
                        "{mode} W={world} rank {rank}: resumed after batch {k}"
                    );
                    assert_eq!(resumed.as_slice(), &full[k + 1..k + 6]);
                }
            }
        }
    }
}

/// With `W = 2` ranks each global step's list is split by rank (rank r takes entries r, r + 2, ...): the
/// ranks' batches interleaved are the consecutive stream of (epoch, position), across epoch boundaries, and
/// every batch is full.
#[test]
fn two_ranks_partition_each_carried_global_step() {
    let (_d, ds) = nine();
    for (batch, world, steps) in [(4usize, 2usize, 9usize), (3, 2, 6), (5, 3, 5)] {
        let c = LoaderConfig {
            world_size: world,
            ..cfg(Sampler::Adaptive { frames: 8 }, batch, None, 5)
        };
        let per_rank: Vec<Vec<Batch>> = (0..world)
            .map(|r| {
                take(
                    &ds,
                    &with(&c, LastBatch::Carry, r),
                    Cursor::default(),
                    steps,
                )
            })
            .collect();
        let mut stream = Vec::new();
        for i in 0..steps {
            let step: Vec<&Batch> = per_rank.iter().map(|bs| &bs[i]).collect();
            for b in &step {
                assert_eq!(b.len(), batch, "B={batch} W={world} step {i}");
                // All ranks are at the same step.
                assert_eq!((b.cursor, b.next), (step[0].cursor, step[0].next));
            }
            for k in 0..batch {
                for b in &step {
                    stream.push((b.samples[k].epoch, b.samples[k].position));
                }
            }
        }
        let want: Vec<(u64, u64)> = (0..(batch * world * steps) as u64)
            .map(|i| (i / 9, i % 9))
            .collect();
        assert_eq!(stream, want, "B={batch} W={world}");
    }
}

/// With an end epoch no step takes a clip of it: the last step stops at the end of the previous epoch (short
/// even with `carry`), the loader then ends, and the epochs before the end are each seen once.
#[test]
fn the_end_epoch_cuts_the_last_carried_step() {
    let s = Split {
        batch_size: 8,
        rank: 0,
        world_size: 1,
        last_batch: LastBatch::Carry,
        end: Some(1),
    };
    let last = s.step(Cursor::new(0, 8), 9).unwrap();
    assert_eq!(last.positions, [Cursor::new(0, 8)]);
    assert_eq!(last.next, Cursor::new(1, 0));
    assert!(s.step(last.next, 9).is_none());
    let (_d, ds) = nine();
    let bs = run(&ds, &nine_b8(Some(3)), Cursor::default());
    assert_eq!(bs.iter().map(Batch::len).collect::<Vec<_>>(), [8, 8, 8, 3]);
    assert_eq!(bs[3].next, Cursor::new(3, 0));
    let stream = specs(&bs);
    assert!(stream.iter().all(|s| s.epoch < 3));
    let short = run(
        &ds,
        &with(&nine_b8(Some(3)), LastBatch::Short, 0),
        Cursor::default(),
    );
    assert_eq!(stream, specs(&short));
    // Resumed from inside the last epoch, it still ends there.
    let resumed = run(&ds, &nine_b8(Some(3)), bs[2].next);
    assert_eq!(resumed.as_slice(), &bs[3..]);
    // Two ranks: 27 clips in steps of 8; the last step (3 clips) gives rank 0 two and rank 1 one.
    let two = LoaderConfig {
        world_size: 2,
        batch_size: 4,
        ..nine_b8(Some(3))
    };
    let r0 = run(&ds, &with(&two, LastBatch::Carry, 0), Cursor::default());
    let r1 = run(&ds, &with(&two, LastBatch::Carry, 1), Cursor::default());
    assert_eq!(r0.iter().map(Batch::len).collect::<Vec<_>>(), [4, 4, 4, 2]);
    assert_eq!(r1.iter().map(Batch::len).collect::<Vec<_>>(), [4, 4, 4, 1]);
    let mut all: Vec<(u64, u64)> = specs(&r0)
        .iter()
        .chain(specs(&r1).iter())
        .map(|s| (s.epoch, s.position))
        .collect();
    all.sort();
    assert_eq!(all, (0..27).map(|i| (i / 9, i % 9)).collect::<Vec<_>>());
}

/// `BatchBuilder` (what evaluation uses) stops at the end epoch too, and `drop` still refuses an epoch
/// shorter than a step while `carry` and `short` accept it.
#[test]
fn builders_end_at_the_end_epoch_and_drop_needs_a_full_step() {
    let (_d, ds) = six();
    let mut b = BatchBuilder::new(
        ds.clone(),
        &cfg(Sampler::Adaptive { frames: 8 }, 4, Some(1), 1),
    )
    .unwrap();
    let first = b.batch(Cursor::default()).unwrap().unwrap();
    assert_eq!(first.len(), 4);
    let second = b.batch(first.next).unwrap().unwrap();
    assert_eq!((second.len(), second.next), (2, Cursor::new(1, 0)));
    assert!(b.batch(second.next).unwrap().is_none());
    let big = cfg(Sampler::Adaptive { frames: 8 }, 7, None, 1);
    for mode in [LastBatch::Carry, LastBatch::Short] {
        assert!(
            BatchBuilder::new(ds.clone(), &with(&big, mode, 0)).is_ok(),
            "{mode}"
        );
    }
    let e = BatchBuilder::new(ds, &with(&big, LastBatch::Drop, 0)).unwrap_err();
    assert!(e.to_string().contains("last_batch = drop"), "{e}");
}

/// Six videos, adaptive T = 8, B = 4, 3 epochs, `short`.
const SIX_B4_SHORT: &[&str] = &[
    "0.0>0.4: 0.0.2.2.0.15.5 0.1.3.3.2.14.3 0.2.1.1.0.7.0 0.3.5.5.6.6.1",
    "0.4>1.0: 0.4.4.4.1.5.0 0.5.0.0.4.17.1",
    "1.0>1.4: 1.0.2.2.0.9.1 1.1.3.3.2.15.6 1.2.4.4.0.8.13 1.3.5.5.14.11.14",
    "1.4>2.0: 1.4.1.1.0.21.9 1.5.0.0.1.11.12",
    "2.0>2.4: 2.0.5.5.18.8.10 2.1.2.2.0.10.0 2.2.3.3.4.2.12 2.3.1.1.0.6.11",
    "2.4>3.0: 2.4.0.0.2.14.6 2.5.4.4.0.6.8",
];

/// The same with `drop`.
const SIX_B4_DROP: &[&str] = &[
    "0.0>1.0: 0.0.2.2.0.15.5 0.1.3.3.2.14.3 0.2.1.1.0.7.0 0.3.5.5.6.6.1",
    "1.0>2.0: 1.0.2.2.0.9.1 1.1.3.3.2.15.6 1.2.4.4.0.8.13 1.3.5.5.14.11.14",
    "2.0>3.0: 2.0.5.5.18.8.10 2.1.2.2.0.10.0 2.2.3.3.4.2.12 2.3.1.1.0.6.11",
];

/// Consecutive T = 4 (48 items), B = 5, W = 3, 2 epochs, `short`, rank 0.
const SIX_B5_W3_SHORT_R0: &[&str] = &[
    "0.0>0.15: 0.0.4.0.4.11.3 0.3.16.2.10.8.3 0.6.33.5.5.23.0 0.9.24.3.6.7.11 0.12.32.5.4.14.7",
    "0.15>0.30: 0.15.0.0.0.20.10 0.18.25.4.0.5.14 0.21.39.5.11.16.5 0.24.15.2.9.8.8 0.27.35.5.7.0.7",
    "0.30>0.45: 0.30.34.5.6.10.11 0.33.26.4.1.7.1 0.36.22.3.4.4.5 0.39.45.5.17.21.11 0.42.23.3.5.6.9",
    "0.45>1.0: 0.45.6.2.0.17.13",
    "1.0>1.15: 1.0.42.5.14.4.1 1.3.33.5.5.17.4 1.6.34.5.6.8.12 1.9.16.2.10.18.1 1.12.14.2.8.0.3",
    "1.15>1.30: 1.15.38.5.10.21.8 1.18.39.5.11.10.2 1.21.29.5.1.13.14 1.24.1.0.1.21.9 1.27.32.5.4.12.10",
    "1.30>1.45: 1.30.20.3.2.20.9 1.33.18.3.0.17.13 1.36.22.3.4.3.4 1.39.35.5.7.22.9 1.42.13.2.7.5.6",
    "1.45>2.0: 1.45.10.2.4.3.14",
];

/// Consecutive T = 4 (48 items), B = 5, W = 3, 2 epochs, `short`, rank 1.
const SIX_B5_W3_SHORT_R1: &[&str] = &[
    "0.0>0.15: 0.1.43.5.15.5.12 0.4.44.5.16.4.4 0.7.10.2.4.20.11 0.10.9.2.3.8.13 0.13.17.2.11.23.11",
    "0.15>0.30: 0.16.7.2.1.14.11 0.19.31.5.3.22.11 0.22.29.5.1.5.2 0.25.27.4.2.13.2 0.28.12.2.6.19.10",
    "0.30>0.45: 0.31.36.5.8.10.3 0.34.38.5.10.0.5 0.37.37.5.9.12.4 0.40.30.5.2.11.10 0.43.18.3.0.4.6",
    "0.45>1.0: 0.46.40.5.12.22.14",
    "1.0>1.15: 1.1.30.5.2.12.11 1.4.19.3.1.9.10 1.7.24.3.6.10.14 1.10.43.5.15.13.5 1.13.6.2.0.10.10",
    "1.15>1.30: 1.16.23.3.5.6.0 1.19.40.5.12.14.5 1.22.31.5.3.8.10 1.25.4.0.4.4.5 1.28.8.2.2.17.2",
    "1.30>1.45: 1.31.47.5.19.23.9 1.34.45.5.17.23.9 1.37.41.5.13.10.0 1.40.2.0.2.0.5 1.43.21.3.3.4.12",
    "1.45>2.0: 1.46.15.2.9.5.7",
];

/// Consecutive T = 4 (48 items), B = 5, W = 3, 2 epochs, `short`, rank 2.
const SIX_B5_W3_SHORT_R2: &[&str] = &[
    "0.0>0.15: 0.2.41.5.13.3.0 0.5.47.5.19.13.6 0.8.20.3.2.2.5 0.11.42.5.14.12.11 0.14.46.5.18.18.6",
    "0.15>0.30: 0.17.19.3.1.20.8 0.20.5.1.0.8.3 0.23.8.2.2.5.10 0.26.3.0.3.8.8 0.29.13.2.7.24.12",
    "0.30>0.45: 0.32.21.3.3.13.0 0.35.14.2.8.2.10 0.38.2.0.2.1.9 0.41.11.2.5.4.0 0.44.28.5.0.24.2",
    "0.45>1.0: 0.47.1.0.1.7.0",
    "1.0>1.15: 1.2.28.5.0.14.4 1.5.36.5.8.23.12 1.8.11.2.5.5.10 1.11.3.0.3.10.9 1.14.5.1.0.18.6",
    "1.15>1.30: 1.17.46.5.18.22.4 1.20.26.4.1.22.10 1.23.12.2.6.15.1 1.26.25.4.0.12.11 1.29.44.5.16.14.2",
    "1.30>1.45: 1.32.9.2.3.10.0 1.35.37.5.9.3.6 1.38.7.2.1.10.14 1.41.17.2.11.8.3 1.44.27.4.2.19.13",
    "1.45>2.0: 1.47.0.0.0.8.7",
];

/// The same with `drop`, rank 0.
const SIX_B5_W3_DROP_R0: &[&str] = &[
    "0.0>0.15: 0.0.4.0.4.11.3 0.3.16.2.10.8.3 0.6.33.5.5.23.0 0.9.24.3.6.7.11 0.12.32.5.4.14.7",
    "0.15>0.30: 0.15.0.0.0.20.10 0.18.25.4.0.5.14 0.21.39.5.11.16.5 0.24.15.2.9.8.8 0.27.35.5.7.0.7",
    "0.30>1.0: 0.30.34.5.6.10.11 0.33.26.4.1.7.1 0.36.22.3.4.4.5 0.39.45.5.17.21.11 0.42.23.3.5.6.9",
    "1.0>1.15: 1.0.42.5.14.4.1 1.3.33.5.5.17.4 1.6.34.5.6.8.12 1.9.16.2.10.18.1 1.12.14.2.8.0.3",
    "1.15>1.30: 1.15.38.5.10.21.8 1.18.39.5.11.10.2 1.21.29.5.1.13.14 1.24.1.0.1.21.9 1.27.32.5.4.12.10",
    "1.30>2.0: 1.30.20.3.2.20.9 1.33.18.3.0.17.13 1.36.22.3.4.3.4 1.39.35.5.7.22.9 1.42.13.2.7.5.6",
];

/// The same with `drop`, rank 1.
const SIX_B5_W3_DROP_R1: &[&str] = &[
    "0.0>0.15: 0.1.43.5.15.5.12 0.4.44.5.16.4.4 0.7.10.2.4.20.11 0.10.9.2.3.8.13 0.13.17.2.11.23.11",
    "0.15>0.30: 0.16.7.2.1.14.11 0.19.31.5.3.22.11 0.22.29.5.1.5.2 0.25.27.4.2.13.2 0.28.12.2.6.19.10",
    "0.30>1.0: 0.31.36.5.8.10.3 0.34.38.5.10.0.5 0.37.37.5.9.12.4 0.40.30.5.2.11.10 0.43.18.3.0.4.6",
    "1.0>1.15: 1.1.30.5.2.12.11 1.4.19.3.1.9.10 1.7.24.3.6.10.14 1.10.43.5.15.13.5 1.13.6.2.0.10.10",
    "1.15>1.30: 1.16.23.3.5.6.0 1.19.40.5.12.14.5 1.22.31.5.3.8.10 1.25.4.0.4.4.5 1.28.8.2.2.17.2",
    "1.30>2.0: 1.31.47.5.19.23.9 1.34.45.5.17.23.9 1.37.41.5.13.10.0 1.40.2.0.2.0.5 1.43.21.3.3.4.12",
];

/// The same with `drop`, rank 2.
const SIX_B5_W3_DROP_R2: &[&str] = &[
    "0.0>0.15: 0.2.41.5.13.3.0 0.5.47.5.19.13.6 0.8.20.3.2.2.5 0.11.42.5.14.12.11 0.14.46.5.18.18.6",
    "0.15>0.30: 0.17.19.3.1.20.8 0.20.5.1.0.8.3 0.23.8.2.2.5.10 0.26.3.0.3.8.8 0.29.13.2.7.24.12",
    "0.30>1.0: 0.32.21.3.3.13.0 0.35.14.2.8.2.10 0.38.2.0.2.1.9 0.41.11.2.5.4.0 0.44.28.5.0.24.2",
    "1.0>1.15: 1.2.28.5.0.14.4 1.5.36.5.8.23.12 1.8.11.2.5.5.10 1.11.3.0.3.10.9 1.14.5.1.0.18.6",
    "1.15>1.30: 1.17.46.5.18.22.4 1.20.26.4.1.22.10 1.23.12.2.6.15.1 1.26.25.4.0.12.11 1.29.44.5.16.14.2",
    "1.30>2.0: 1.32.9.2.3.10.0 1.35.37.5.9.3.6 1.38.7.2.1.10.14 1.41.17.2.11.8.3 1.44.27.4.2.19.13",
];

/// Six videos, adaptive T = 8, B = 2, W = 4 (a step of 8 over an epoch of 6), 2 epochs, `short`, rank 0.
const SIX_B2_W4_SHORT_R0: &[&str] = &[
    "0.0>1.0: 0.0.2.2.0.15.5 0.4.4.4.1.5.0",
    "1.0>2.0: 1.0.2.2.0.9.1 1.4.1.1.0.21.9",
];

/// Six videos, adaptive T = 8, B = 2, W = 4 (a step of 8 over an epoch of 6), 2 epochs, `short`, rank 1.
const SIX_B2_W4_SHORT_R1: &[&str] = &[
    "0.0>1.0: 0.1.3.3.2.14.3 0.5.0.0.4.17.1",
    "1.0>2.0: 1.1.3.3.2.15.6 1.5.0.0.1.11.12",
];

/// Six videos, adaptive T = 8, B = 2, W = 4 (a step of 8 over an epoch of 6), 2 epochs, `short`, rank 2.
const SIX_B2_W4_SHORT_R2: &[&str] = &["0.0>1.0: 0.2.1.1.0.7.0", "1.0>2.0: 1.2.4.4.0.8.13"];

/// Six videos, adaptive T = 8, B = 2, W = 4 (a step of 8 over an epoch of 6), 2 epochs, `short`, rank 3.
const SIX_B2_W4_SHORT_R3: &[&str] = &["0.0>1.0: 0.3.5.5.6.6.1", "1.0>2.0: 1.3.5.5.14.11.14"];

/// Nine videos, adaptive T = 8, B = 8, 3 epochs, `short` (the demo's 8, 1, 8, 1, ...).
const NINE_B8_SHORT: &[&str] = &[
    "0.0>0.8: 0.0.6.6.6.7.5 0.1.4.4.0.17.7 0.2.3.3.2.21.1 0.3.5.5.16.10.1 0.4.7.7.13.21.4 0.5.2.2.2.13.0 0.6.8.8.5.1.10 0.7.0.0.4.8.5",
    "0.8>1.0: 0.8.1.1.0.1.7",
    "1.0>1.8: 1.0.8.8.2.10.11 1.1.2.2.1.5.13 1.2.6.6.2.19.5 1.3.1.1.0.18.3 1.4.7.7.6.4.0 1.5.3.3.5.6.6 1.6.0.0.2.16.1 1.7.5.5.8.5.12",
    "1.8>2.0: 1.8.4.4.0.17.8",
    "2.0>2.8: 2.0.6.6.0.7.13 2.1.3.3.6.13.3 2.2.4.4.0.22.1 2.3.2.2.10.5.10 2.4.8.8.7.7.8 2.5.1.1.0.8.12 2.6.5.5.13.20.2 2.7.0.0.2.19.12",
    "2.8>3.0: 2.8.7.7.3.17.7",
];

/// The same with `drop`.
const NINE_B8_DROP: &[&str] = &[
    "0.0>1.0: 0.0.6.6.6.7.5 0.1.4.4.0.17.7 0.2.3.3.2.21.1 0.3.5.5.16.10.1 0.4.7.7.13.21.4 0.5.2.2.2.13.0 0.6.8.8.5.1.10 0.7.0.0.4.8.5",
    "1.0>2.0: 1.0.8.8.2.10.11 1.1.2.2.1.5.13 1.2.6.6.2.19.5 1.3.1.1.0.18.3 1.4.7.7.6.4.0 1.5.3.3.5.6.6 1.6.0.0.2.16.1 1.7.5.5.8.5.12",
    "2.0>3.0: 2.0.6.6.0.7.13 2.1.3.3.6.13.3 2.2.4.4.0.22.1 2.3.2.2.10.5.10 2.4.8.8.7.7.8 2.5.1.1.0.8.12 2.6.5.5.13.20.2 2.7.0.0.2.19.12",
];
