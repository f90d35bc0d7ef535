//! The dataloader on synthetic shards: tensor layout, clip-consistent crops, codecs, determinism and errors.

use crate::loader_support;

use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{
    Batch, BatchBuilder, Cursor, LastBatch, Loader, LoaderConfig, LoaderError,
};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::schema::Codec;
use avdc_datasets::transform::{Preprocess, Size};
use loader_support::{H, LENGTHS, W, avdc, standard};

/// Centre crop 32x24 of 40x30 at (4, 3), then a random 16x16 inside it: x in [4, 20], y in [3, 11].
fn crop_preset() -> Preprocess {
    Preprocess {
        center_crop: Some(Size::new(32, 24)),
        random_crop: Some(Size::new(16, 16)),
        ..Preprocess::default()
    }
}

fn config(sampler: Sampler, batch: usize) -> LoaderConfig {
    LoaderConfig {
        seed: 5,
        epochs: Some(1),
        ..LoaderConfig::new(sampler, crop_preset(), batch)
    }
}

fn open(codec: Codec) -> (tempfile::TempDir, Arc<Dataset>) {
    let (dir, path) = standard(codec);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    (dir, ds)
}

fn all_batches(ds: &Arc<Dataset>, cfg: &LoaderConfig, start: Cursor) -> Vec<Batch> {
    Loader::new(ds.clone(), cfg, start)
        .unwrap()
        .map(|b| b.unwrap())
        .collect()
}

/// Checks every value of a batch against the synthetic pixel formula (R = v·40 + t, G = y, B = x) at the
/// sample's frame indices and crop window.
fn check_pixels(b: &Batch) {
    let [n, c, h, w] = b.x_shape;
    assert_eq!(b.x_cond_shape, [n, 3, h, w]);
    assert_eq!(b.x.len(), n * c * h * w);
    for (i, s) in b.samples.iter().enumerate() {
        let (cx, cy) = s.crop;
        assert!(
            (4..=20).contains(&cx) && (3..=11).contains(&cy),
            "crop {:?}",
            s.crop
        );
        for (slot, &t) in s.indices.iter().enumerate() {
            for ch in 0..3 {
                for y in 0..h {
                    for x in 0..w {
                        let got = if slot == 0 {
                            b.x_cond[((i * 3 + ch) * h + y) * w + x]
                        } else {
                            // Frame-major: channel 3·f + c for future frame f = slot − 1.
                            b.x[((i * c + 3 * (slot - 1) + ch) * h + y) * w + x]
                        };
                        let want = match ch {
                            0 => s.video * 40 + t,
                            1 => cy as usize + y,
                            _ => cx as usize + x,
                        };
                        assert_eq!(
                            got,
                            want as f32 / 255.0,
                            "sample {i} slot {slot} ch {ch} ({x},{y})"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn batches_are_frame_major_with_one_crop_per_clip() {
    let (_dir, ds) = open(Codec::Raw);
    let cfg = config(Sampler::Adaptive { frames: 8 }, 4);
    let batches = all_batches(&ds, &cfg, Cursor::default());
    // 6 videos, one item each, batch 4, one epoch: 4 + 2 (no step takes a clip of the end epoch).
    assert_eq!(
        batches.iter().map(Batch::len).collect::<Vec<_>>(),
        vec![4, 2]
    );
    assert_eq!(batches[0].x_shape, [4, 21, 16, 16]);
    let mut videos: Vec<usize> = batches
        .iter()
        .flat_map(|b| b.samples.iter().map(|s| s.video))
        .collect();
    videos.sort();
    assert_eq!(videos, vec![0, 1, 2, 3, 4, 5]);
    for b in &batches {
        check_pixels(b);
        for (s, task) in b.samples.iter().zip(&b.tasks) {
            assert_eq!(task, &format!("task {}", s.video % 3));
            assert_eq!(s.length, LENGTHS[s.video]);
            assert_eq!(
                s.indices,
                Sampler::Adaptive { frames: 8 }
                    .indices(s.length, s.start)
                    .unwrap()
            );
            assert_eq!(*s.indices.last().unwrap(), s.length - 1);
        }
        // task_ids index the sorted distinct texts.
        for (id, task) in b.task_ids.iter().zip(&b.tasks) {
            assert_eq!(&["task 0", "task 1", "task 2"][*id as usize], task);
        }
    }
}

#[test]
fn png_and_raw_shards_give_identical_batches() {
    let (_d1, raw) = open(Codec::Raw);
    let (_d2, png) = open(Codec::Png);
    for sampler in [
        Sampler::Adaptive { frames: 8 },
        Sampler::Consecutive { frames: 4 },
        Sampler::Uniform { frames: 7 },
    ] {
        let cfg = config(sampler, 3);
        let a = all_batches(&raw, &cfg, Cursor::default());
        let b = all_batches(&png, &cfg, Cursor::default());
        assert_eq!(a, b, "{sampler:?}");
        a.iter().for_each(check_pixels);
    }
}

#[test]
fn consecutive_visits_every_frame_once_per_epoch() {
    let (_dir, ds) = open(Codec::Raw);
    let cfg = config(Sampler::Consecutive { frames: 8 }, 5);
    let batches = all_batches(&ds, &cfg, Cursor::default());
    let total: usize = LENGTHS.iter().sum();
    let mut seen: Vec<(usize, usize)> = batches
        .iter()
        .flat_map(|b| b.samples.iter().map(|s| (s.video, s.start)))
        .collect();
    assert_eq!(seen.len(), total);
    seen.sort();
    let want: Vec<(usize, usize)> = LENGTHS
        .iter()
        .enumerate()
        .flat_map(|(v, &l)| (0..l).map(move |s| (v, s)))
        .collect();
    assert_eq!(seen, want);
    batches.iter().for_each(check_pixels);
}

#[test]
fn same_seed_same_batches_for_any_thread_count() {
    let (_dir, ds) = open(Codec::Png);
    let mut cfg = config(Sampler::Adaptive { frames: 8 }, 2);
    cfg.epochs = Some(3);
    cfg.threads = 1;
    let one = all_batches(&ds, &cfg, Cursor::default());
    cfg.threads = 2;
    cfg.prefetch = 1;
    let two = all_batches(&ds, &cfg, Cursor::default());
    assert_eq!(one, two);
    // Epochs differ from each other (new shuffle, new starts and crops), and another seed gives another order.
    let per_epoch = |bs: &[Batch], e: u64| -> Vec<(usize, usize, (u32, u32))> {
        bs.iter()
            .filter(|b| b.cursor.epoch == e)
            .flat_map(|b| b.samples.iter().map(|s| (s.video, s.start, s.crop)))
            .collect()
    };
    assert_ne!(per_epoch(&one, 0), per_epoch(&one, 1));
    cfg.seed = 6;
    let other = all_batches(&ds, &cfg, Cursor::default());
    assert_ne!(per_epoch(&one, 0), per_epoch(&other, 0));
}

#[test]
fn sample_is_a_pure_function_of_seed_epoch_position() {
    let (_dir, ds) = open(Codec::Raw);
    let mut cfg = config(Sampler::Adaptive { frames: 8 }, 4);
    cfg.epochs = Some(2);
    let batches = all_batches(&ds, &cfg, Cursor::default());
    let builder = BatchBuilder::new(ds.clone(), &cfg).unwrap();
    let plan = builder.plan();
    for b in &batches {
        for s in &b.samples {
            let order = plan.order(s.epoch);
            let (again, _) = plan.sample(s.epoch, s.position, &order).unwrap();
            assert_eq!(&again, s);
        }
    }
}

#[test]
fn without_shuffle_the_order_is_the_dataset_order() {
    let (_dir, ds) = open(Codec::Raw);
    let cfg = LoaderConfig {
        shuffle: false,
        ..config(Sampler::Uniform { frames: 7 }, 6)
    };
    let b = &all_batches(&ds, &cfg, Cursor::default())[0];
    assert_eq!(
        b.samples.iter().map(|s| s.video).collect::<Vec<_>>(),
        vec![0, 1, 2, 3, 4, 5]
    );
    // Uniform is fixed per video: first frame ... last frame.
    assert_eq!(b.samples[2].indices, vec![0, 1, 3, 5, 7, 9, 11]);
    assert_eq!(b.samples[1].indices, vec![0; 7]);
}

#[test]
fn bridge_preset_resizes_to_48x64() {
    let (_dir, ds) = open(Codec::Raw);
    let cfg = LoaderConfig {
        epochs: Some(1),
        ..avdc::bridge_loader(4)
    };
    let b = &all_batches(&ds, &cfg, Cursor::default())[0];
    assert_eq!(b.x_shape, [4, 18, 48, 64]);
    assert_eq!(b.x_cond_shape, [4, 3, 48, 64]);
    assert!(b.x.iter().chain(&b.x_cond).all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn configuration_errors_name_the_key() {
    let (_dir, ds) = open(Codec::Raw);
    let bad_rank = LoaderConfig {
        rank: 2,
        world_size: 2,
        ..config(avdc::metaworld_sampler(), 2)
    };
    assert!(matches!(
        BatchBuilder::new(ds.clone(), &bad_rank),
        Err(LoaderError::Config { key: "rank", .. })
    ));
    let zero = config(avdc::metaworld_sampler(), 0);
    assert!(matches!(
        BatchBuilder::new(ds.clone(), &zero),
        Err(LoaderError::Config {
            key: "batch_size",
            ..
        })
    ));
    // A crop bigger than the frames names the video.
    let crop = Preprocess {
        center_crop: Some(Size::new(160, 160)),
        ..Preprocess::default()
    };
    let big = LoaderConfig {
        preprocess: crop,
        ..config(avdc::metaworld_sampler(), 2)
    };
    let err = BatchBuilder::new(ds.clone(), &big).unwrap_err();
    assert!(err.to_string().contains("video 0"), "{err}");
    // `drop` with more ranks x batch than samples leaves nothing to load.
    let empty = LoaderConfig {
        last_batch: LastBatch::Drop,
        ..config(avdc::metaworld_sampler(), 7)
    };
    assert!(matches!(
        BatchBuilder::new(ds.clone(), &empty),
        Err(LoaderError::Empty { .. })
    ));
    assert_eq!((W, H), (40, 30));
}

#[test]
fn mixed_frame_sizes_without_resize_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let recs = vec![
        loader_support::record(0, 3, 40, 30, Codec::Raw),
        loader_support::record(1, 3, 20, 30, Codec::Raw),
    ];
    loader_support::write_dataset(dir.path(), &recs, Codec::Raw, 1 << 30);
    let ds = Arc::new(Dataset::open(dir.path()).unwrap());
    let cfg = LoaderConfig::new(avdc::metaworld_sampler(), Preprocess::default(), 2);
    assert!(matches!(
        BatchBuilder::new(ds.clone(), &cfg),
        Err(LoaderError::MixedSizes { video: 1, .. })
    ));
    // With a resize in the preset they can share a batch.
    let cfg = LoaderConfig::new(
        avdc::metaworld_sampler(),
        Preprocess {
            resize: Some(Size::new(8, 8)),
            ..Preprocess::default()
        },
        2,
    );
    assert!(BatchBuilder::new(ds, &cfg).is_ok());
}

#[test]
fn clip_cache_changes_nothing_but_speed() {
    let (_d1, png) = open(Codec::Png);
    // Bridge preset: uniform sampler + plain resize = deterministic samples, cached (1 GiB by default).
    let cached = LoaderConfig {
        epochs: Some(3),
        seed: 4,
        ..avdc::bridge_loader(4)
    };
    assert!(cached.cache_bytes > 0);
    let plain = LoaderConfig {
        cache_bytes: 0,
        ..cached.clone()
    };
    // A budget that holds only a few clips: partly cached.
    let tiny = LoaderConfig {
        cache_bytes: 3 * 7 * 64 * 48 * 3,
        ..cached.clone()
    };
    let a = all_batches(&png, &plain, Cursor::default());
    // 6 clips per epoch, 3 epochs, batches of 4 carried across the epochs: 4, 4, 4, 4, 2.
    assert_eq!(a.len(), 5);
    assert_eq!(all_batches(&png, &cached, Cursor::default()), a);
    assert_eq!(all_batches(&png, &tiny, Cursor::default()), a);
    // A random sampler is never cached (its clips differ per epoch), so the option is inert there.
    let mw = LoaderConfig {
        cache_bytes: 1 << 30,
        ..config(Sampler::Adaptive { frames: 8 }, 3)
    };
    let b = all_batches(&png, &mw, Cursor::default());
    assert_eq!(
        b,
        all_batches(
            &png,
            &LoaderConfig {
                cache_bytes: 0,
                ..mw.clone()
            },
            Cursor::default()
        )
    );
    b.iter().for_each(check_pixels);
}

/// The loader's threads (its decode pool and the background thread) run at the lowest CPU priority, so a
/// training run's compute threads, one per core, get the cores first.
#[cfg(target_os = "linux")]
#[test]
fn loader_threads_yield_the_cores_to_compute() {
    use avdc_datasets::loader::LOADER_NICE;
    // (name, nice) of this process's threads named avdc-loader*; the nice value is field 19 of `stat`,
    // counted after the parenthesised name.
    fn loader_threads() -> Vec<(String, i32)> {
        let mut out = Vec::new();
        for task in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
            let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
            let comm = comm.trim().to_string();
            if !comm.starts_with("avdc-loader") {
                continue;
            }
            let stat = std::fs::read_to_string(task.path().join("stat")).unwrap_or_default();
            let Some((_, rest)) = stat.rsplit_once(')') else {
                continue;
            };
            let nice = rest.split_whitespace().nth(16).and_then(|v| v.parse().ok());
            if let Some(nice) = nice {
                out.push((comm, nice));
            }
        }
        out
    }
    let (_dir, ds) = open(Codec::Png);
    // No end epoch: the background thread fills its queue and waits, so every thread stays alive.
    let cfg = LoaderConfig {
        threads: 2,
        epochs: None,
        ..config(Sampler::Adaptive { frames: 8 }, 2)
    };
    let loader = Loader::new(ds, &cfg, Cursor::default()).unwrap();
    // The threads set their priority as they start: wait for them.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let seen = loop {
        let seen = loader_threads();
        let pool = seen.iter().filter(|(n, _)| n != "avdc-loader").count();
        let ready = seen.iter().any(|(n, _)| n == "avdc-loader") && pool >= 2;
        if ready && seen.iter().all(|(_, nice)| *nice == LOADER_NICE) {
            break seen;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "loader threads (name, nice): {seen:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert!(seen.len() >= 3, "{seen:?}");
    drop(loader);
}
