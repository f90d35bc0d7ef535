//! Resumption from a saved cursor and the rank split, on synthetic shards.

use crate::loader_support;

use std::collections::BTreeSet;
use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{Batch, Cursor, LastBatch, Loader, LoaderConfig, Split};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::schema::Codec;
use avdc_datasets::transform::{Preprocess, Size};
use loader_support::{LENGTHS, standard};

fn cfg(sampler: Sampler, batch: usize, epochs: u64) -> LoaderConfig {
    let pre = Preprocess {
        random_crop: Some(Size::new(16, 16)),
        ..Preprocess::default()
    };
    LoaderConfig {
        seed: 77,
        epochs: Some(epochs),
        ..LoaderConfig::new(sampler, pre, batch)
    }
}

fn run(ds: &Arc<Dataset>, c: &LoaderConfig, start: Cursor) -> Vec<Batch> {
    Loader::new(ds.clone(), c, start)
        .unwrap()
        .map(|b| b.unwrap())
        .collect()
}

#[test]
fn resuming_from_any_saved_cursor_gives_the_uninterrupted_batches() {
    let (_dir, path) = standard(Codec::Raw);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    for sampler in [
        Sampler::Adaptive { frames: 8 },
        Sampler::Consecutive { frames: 8 },
    ] {
        let c = cfg(sampler, 4, 3);
        let full = run(&ds, &c, Cursor::default());
        assert!(full.len() > 4);
        for k in 0..full.len() {
            // A run that stopped after batch k saved `full[k].next`; restarting there continues identically.
            let saved = serde_json::to_string(&full[k].next).unwrap();
            let cursor: Cursor = serde_json::from_str(&saved).unwrap();
            let resumed = run(&ds, &c, cursor);
            assert_eq!(
                resumed.as_slice(),
                &full[k + 1..],
                "{sampler:?} resumed after batch {k}"
            );
        }
    }
}

#[test]
fn cursors_advance_by_steps_and_roll_over_epochs() {
    let (_dir, path) = standard(Codec::Raw);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    let short = LoaderConfig {
        last_batch: LastBatch::Short,
        ..cfg(Sampler::Adaptive { frames: 8 }, 4, 2)
    };
    let full = run(&ds, &short, Cursor::default());
    // 6 items, B = 4, `short`: per epoch a batch of 4 then of 2.
    let cursors: Vec<(Cursor, Cursor)> = full.iter().map(|b| (b.cursor, b.next)).collect();
    assert_eq!(
        cursors,
        vec![
            (Cursor::new(0, 0), Cursor::new(0, 4)),
            (Cursor::new(0, 4), Cursor::new(1, 0)),
            (Cursor::new(1, 0), Cursor::new(1, 4)),
            (Cursor::new(1, 4), Cursor::new(2, 0)),
        ]
    );
    // `carry` (the default): the second step takes epoch 0's last 2 and epoch 1's first 2.
    let full = run(
        &ds,
        &cfg(Sampler::Adaptive { frames: 8 }, 4, 2),
        Cursor::default(),
    );
    let cursors: Vec<(Cursor, Cursor)> = full.iter().map(|b| (b.cursor, b.next)).collect();
    assert_eq!(
        cursors,
        vec![
            (Cursor::new(0, 0), Cursor::new(0, 4)),
            (Cursor::new(0, 4), Cursor::new(1, 2)),
            (Cursor::new(1, 2), Cursor::new(2, 0)),
        ]
    );
}

/// Every position of every epoch is taken by exactly one rank (`short` and `drop`, whose steps stay in one
/// epoch and start at multiples of B·W).
fn check_partition(ds: &Arc<Dataset>, c: &LoaderConfig, epochs: u64, epoch_len: u64) {
    let world = c.world_size;
    let mut seen: Vec<Vec<u64>> = vec![Vec::new(); epochs as usize];
    let mut items: Vec<Vec<u64>> = vec![Vec::new(); epochs as usize];
    let mut batches_per_rank = Vec::new();
    for rank in 0..world {
        let rc = LoaderConfig { rank, ..c.clone() };
        let bs = run(ds, &rc, Cursor::default());
        batches_per_rank.push(bs.len());
        for b in &bs {
            assert!(b.len() <= c.batch_size);
            for s in &b.samples {
                // Steps start at multiples of B·W, so rank r holds the positions ≡ r (mod W).
                assert_eq!(s.position % world as u64, rank as u64);
                seen[s.epoch as usize].push(s.position);
                items[s.epoch as usize].push(s.item);
            }
        }
    }
    for e in 0..epochs as usize {
        let mut p = seen[e].clone();
        p.sort();
        let unique: BTreeSet<u64> = p.iter().copied().collect();
        assert_eq!(
            unique.len(),
            p.len(),
            "epoch {e}: a position went to two ranks"
        );
        if c.last_batch == LastBatch::Drop {
            let kept = epoch_len - epoch_len % (c.batch_size * world) as u64;
            assert_eq!(p, (0..kept).collect::<Vec<_>>(), "epoch {e}");
            assert!(
                batches_per_rank.iter().all(|&n| n == batches_per_rank[0]),
                "{batches_per_rank:?}"
            );
        } else {
            assert_eq!(
                p,
                (0..epoch_len).collect::<Vec<_>>(),
                "epoch {e}: lost a position"
            );
            let mut it = items[e].clone();
            it.sort();
            assert_eq!(it, (0..epoch_len).collect::<Vec<_>>(), "epoch {e}: items");
        }
    }
}

#[test]
fn ranks_split_each_epoch_without_overlap_or_loss() {
    let (_dir, path) = standard(Codec::Png);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    let frames: u64 = LENGTHS.iter().sum::<usize>() as u64;
    for world in [1, 2, 3, 4] {
        for last_batch in [LastBatch::Short, LastBatch::Drop] {
            let c = LoaderConfig {
                world_size: world,
                last_batch,
                ..cfg(Sampler::Consecutive { frames: 4 }, 3, 2)
            };
            check_partition(&ds, &c, 2, frames);
            let c = LoaderConfig {
                world_size: world,
                last_batch,
                ..cfg(Sampler::Adaptive { frames: 8 }, 1, 2)
            };
            check_partition(&ds, &c, 2, LENGTHS.len() as u64);
        }
    }
}

#[test]
fn the_rank_split_of_a_step_is_strided() {
    // Step at position 12 with B = 3, W = 4 covers 12..24; rank 1 takes 13, 17, 21.
    let s = Split {
        batch_size: 3,
        rank: 1,
        world_size: 4,
        last_batch: LastBatch::Short,
        end: None,
    };
    let at = |e, ps: &[u64]| ps.iter().map(|&p| Cursor::new(e, p)).collect::<Vec<_>>();
    let step = s.step(Cursor::new(0, 12), 30).unwrap();
    assert_eq!(step.positions, at(0, &[13, 17, 21]));
    assert_eq!(step.next, Cursor::new(0, 24));
    // The short last step 24..30: rank 1 takes 25, 29; the cursor rolls over.
    let last = s.step(step.next, 30).unwrap();
    assert_eq!(last.positions, at(0, &[25, 29]));
    assert_eq!(last.next, Cursor::new(1, 0));
    // Carried, the step 24..30 goes on with 0..6 of epoch 1: rank 1 takes entries 1, 5, 9 of the 12.
    let c = Split {
        last_batch: LastBatch::Carry,
        ..s
    };
    assert_eq!(c.step(Cursor::new(0, 12), 30).unwrap(), step);
    let carried = c.step(step.next, 30).unwrap();
    assert_eq!(
        carried.positions,
        [Cursor::new(0, 25), Cursor::new(0, 29), Cursor::new(1, 3)]
    );
    assert_eq!(carried.next, Cursor::new(1, 6));
    // With `drop` the partial step is skipped: the epoch ends at 24.
    let d = Split {
        last_batch: LastBatch::Drop,
        ..s
    };
    assert_eq!(
        d.step(Cursor::new(0, 12), 30).unwrap().next,
        Cursor::new(1, 0)
    );
    assert_eq!(
        d.step(Cursor::new(0, 24), 30).unwrap().cursor,
        Cursor::new(1, 0)
    );
}
