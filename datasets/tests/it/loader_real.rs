//! The Meta-World preset on real data: `testdata/data/metaworld-avdc-dense` (11 videos, 290 frames of 320x240
//! PNG; `AVDC_SHARED_DATA` overrides the folder), written into `png` and `raw` shards.

use crate::loader_support;

use std::sync::Arc;

use avdc_datasets::Dataset;
use avdc_datasets::loader::{Batch, Cursor, Loader, LoaderConfig};
use avdc_datasets::schema::Codec;
use loader_support::{avdc, metaworld_records, shared_data, write_dataset};

fn load(codec: Codec) -> (tempfile::TempDir, Arc<Dataset>) {
    let recs = metaworld_records(&shared_data().join("metaworld-avdc-dense"), codec);
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), &recs, codec, 8 << 20);
    let ds = Arc::new(Dataset::open(dir.path()).unwrap());
    (dir, ds)
}

#[test]
fn metaworld_preset_on_real_frames() {
    let (_d1, png) = load(Codec::Png);
    let (_d2, raw) = load(Codec::Raw);
    // README of metaworld-avdc-dense: 11 videos, 290 PNGs, door-open has 29 kept frames.
    assert_eq!(png.len(), 11);
    assert_eq!(png.metas().iter().map(|m| m.num_frames).sum::<u32>(), 290);
    let door = png
        .metas()
        .iter()
        .find(|m| m.task == "door open")
        .expect("door-open video");
    assert_eq!(door.num_frames, 29);
    let cfg = LoaderConfig {
        seed: 3,
        epochs: Some(2),
        ..avdc::metaworld_loader(4)
    };
    let a: Vec<Batch> = Loader::new(png.clone(), &cfg, Cursor::default())
        .unwrap()
        .map(|b| b.unwrap())
        .collect();
    let b: Vec<Batch> = Loader::new(raw.clone(), &cfg, Cursor::default())
        .unwrap()
        .map(|b| b.unwrap())
        .collect();
    assert_eq!(a, b, "png and raw shards must give identical batches");
    // 11 videos per epoch, B = 4, two epochs: full batches across the epoch boundary (the third takes epoch
    // 0's last 3 clips and epoch 1's first), then the end epoch cuts the last one short.
    assert_eq!(
        a.iter().map(Batch::len).collect::<Vec<_>>(),
        vec![4, 4, 4, 4, 4, 2]
    );
    assert_eq!(
        a[2].samples.iter().map(|s| s.epoch).collect::<Vec<_>>(),
        vec![0, 0, 0, 1]
    );
    for batch in &a {
        assert_eq!(batch.x_shape[1..], [21, 128, 128]);
        for (i, s) in batch.samples.iter().enumerate() {
            // CenterCrop 160 then RandomCrop 128 of 320x240: corner in [80, 112] x [40, 72].
            assert!(
                (80..=112).contains(&s.crop.0) && (40..=72).contains(&s.crop.1),
                "{:?}",
                s.crop
            );
            assert_eq!(*s.indices.last().unwrap(), s.length - 1);
            // Every slot equals the decoded source frame cropped at the sample's window, divided by 255.
            for (slot, &t) in s.indices.iter().enumerate() {
                let img = png.decode_frame(s.video, t).unwrap();
                for c in 0..3 {
                    for y in (0..128).step_by(9) {
                        for x in (0..128).step_by(7) {
                            let v = img.get_pixel(s.crop.0 + x, s.crop.1 + y)[c];
                            let got = if slot == 0 {
                                batch.x_cond[((i * 3 + c) * 128 + y as usize) * 128 + x as usize]
                            } else {
                                batch.x[((i * 21 + 3 * (slot - 1) + c) * 128 + y as usize) * 128
                                    + x as usize]
                            };
                            assert_eq!(
                                got,
                                v as f32 / 255.0,
                                "sample {i} slot {slot} c {c} ({x},{y})"
                            );
                        }
                    }
                }
            }
        }
    }
}
