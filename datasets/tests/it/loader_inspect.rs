//! `avdc-data sample`'s library side: the printed clips are the loader's, and the strips show its pixels.

use crate::loader_support;

use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::inspect::{SampleOptions, sample_lines, sample_specs, write_strips};
use avdc_datasets::loader::{Cursor, Loader, LoaderConfig};
use avdc_datasets::sampler::Sampler;
use avdc_datasets::schema::Codec;
use avdc_datasets::transform::{Preprocess, Size};
use loader_support::{LENGTHS, standard};

fn preset() -> Preprocess {
    Preprocess {
        center_crop: Some(Size::new(32, 24)),
        random_crop: Some(Size::new(16, 16)),
        ..Preprocess::default()
    }
}

#[test]
fn printed_samples_are_the_training_order() {
    let (_dir, path) = standard(Codec::Png);
    let ds = Arc::new(Dataset::open(&path).unwrap());
    let sampler = Sampler::Adaptive { frames: 8 };
    // 15 samples: all of epoch 0 (6), epoch 1 (6) and the start of epoch 2.
    let opts = SampleOptions {
        sampler,
        count: 15,
        seed: 9,
        shuffle: true,
        preprocess: Some(preset()),
    };
    let specs = sample_specs(&ds, &opts).unwrap();
    let cfg = LoaderConfig {
        seed: 9,
        epochs: Some(3),
        ..LoaderConfig::new(sampler, preset(), 1)
    };
    let from_loader: Vec<_> = Loader::new(ds.clone(), &cfg, Cursor::default())
        .unwrap()
        .map(|b| b.unwrap().samples.remove(0))
        .take(15)
        .collect();
    assert_eq!(specs, from_loader);
    let lines = sample_lines(&ds, &specs);
    for (l, s) in lines.iter().zip(&specs) {
        assert_eq!(
            (l.video, l.length, l.start, &l.indices),
            (s.video, LENGTHS[s.video], s.start, &s.indices)
        );
        assert_eq!(l.indices[0], l.start);
    }
    let json: serde_json::Value = serde_json::to_value(&lines[0]).unwrap();
    for key in ["video", "length", "start", "indices"] {
        assert!(json.get(key).is_some(), "missing {key} in {json}");
    }
}

#[test]
fn strips_hold_the_preprocessed_frames_side_by_side() {
    let (_dir, path) = standard(Codec::Raw);
    let ds = Dataset::open(&path).unwrap();
    let opts = SampleOptions {
        sampler: Sampler::Consecutive { frames: 4 },
        count: 5,
        seed: 1,
        shuffle: false,
        preprocess: Some(preset()),
    };
    let specs = sample_specs(&ds, &opts).unwrap();
    let out = tempfile::tempdir().unwrap();
    let paths = write_strips(&ds, &opts, &specs, out.path()).unwrap();
    assert_eq!(paths.len(), 5);
    for (p, s) in paths.iter().zip(&specs) {
        let img = image::open(p).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (4 * 16, 16));
        for (slot, &t) in s.indices.iter().enumerate() {
            for (x, y) in [(0u32, 0u32), (15, 15), (7, 3)] {
                let px = img.get_pixel(slot as u32 * 16 + x, y);
                // Synthetic frames: R = v·40 + t, G = source y, B = source x.
                assert_eq!(
                    px.0,
                    [
                        (s.video * 40 + t) as u8,
                        (s.crop.1 + y) as u8,
                        (s.crop.0 + x) as u8
                    ]
                );
            }
        }
    }
    // No temporary files are left behind.
    let names: Vec<String> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(
        names
            .iter()
            .all(|n| n.ends_with(".png") && !n.ends_with(".tmp")),
        "{names:?}"
    );
}
