//! The frame samplers against hand-computed index tables (formulas of `docs/reference.md#frame-sampling`),
//! edge cases included: L = 1, L < T, s = L − 1.

use avdc_datasets::sampler::{ItemIndex, Sampler, SamplerError, SamplerKind, uniform_below};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn idx(s: Sampler, len: usize, start: usize) -> Vec<usize> {
    s.indices(len, start).unwrap()
}

#[test]
fn adaptive_matches_hand_table() {
    let s = Sampler::Adaptive { frames: 8 };
    // AVDC datasets.py:283-297, T = 8: N = L - s, k_i = s + int(i*(N-1)/7) for i = 0..6, then L-1.
    // L = 133 (AVDC's sample), s = 0: N = 133, i*132/7 = 0, 18.86, 37.71, 56.57, 75.43, 94.29, 113.14 -> floor.
    assert_eq!(idx(s, 133, 0), vec![0, 18, 37, 56, 75, 94, 113, 132]);
    // L = 133, s = 100: N = 33, i*32/7 = 0, 4.57, 9.14, 13.71, 18.29, 22.86, 27.43 -> 100 + floor.
    assert_eq!(
        idx(s, 133, 100),
        vec![100, 104, 109, 113, 118, 122, 127, 132]
    );
    // L = 29 (door-open, dense set), s = 3: N = 26, i*25/7 = 0, 3.57, 7.14, 10.71, 14.29, 17.86, 21.43.
    assert_eq!(idx(s, 29, 3), vec![3, 6, 10, 13, 17, 20, 24, 28]);
    // N < T: L = 10, s = 6: N = 4, i*3/7 = 0, .43, .86, 1.29, 1.71, 2.14, 2.57 -> 6,6,6,7,7,8,8 then 9.
    assert_eq!(idx(s, 10, 6), vec![6, 6, 6, 7, 7, 8, 8, 9]);
    // s = L - 1: a static clip of the last frame.
    assert_eq!(idx(s, 10, 9), vec![9; 8]);
    // L = 1: the only frame, 8 times.
    assert_eq!(idx(s, 1, 0), vec![0; 8]);
    // L < T with s = 0: L = 5, N = 5, i*4/7 = 0, .57, 1.14, 1.71, 2.29, 2.86, 3.43 -> 0,0,1,1,2,2,3 then 4.
    assert_eq!(idx(s, 5, 0), vec![0, 0, 1, 1, 2, 2, 3, 4]);
    // A start past the end is clamped to L - 1.
    assert_eq!(idx(s, 5, 17), vec![4; 8]);
}

#[test]
fn consecutive_matches_hand_table() {
    let s = Sampler::Consecutive { frames: 8 };
    // AVDC datasets.py:395: start..start+7, indices >= len replaced by the last frame.
    assert_eq!(idx(s, 23, 0), vec![0, 1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(idx(s, 23, 15), vec![15, 16, 17, 18, 19, 20, 21, 22]);
    assert_eq!(idx(s, 23, 18), vec![18, 19, 20, 21, 22, 22, 22, 22]);
    assert_eq!(idx(s, 23, 22), vec![22; 8]);
    assert_eq!(idx(s, 1, 0), vec![0; 8]);
    assert_eq!(idx(s, 3, 1), vec![1, 2, 2, 2, 2, 2, 2, 2]);
    // Every frame is an item.
    assert_eq!(s.items_per_video(23), 23);
}

#[test]
fn uniform_matches_hand_table() {
    let s = Sampler::Uniform { frames: 7 };
    // AVDC datasets.py:20-79, T = 7: floor(i*(L-1)/6) for i = 0..5, then L-1.
    // L = 38: i*37/6 = 0, 6.17, 12.33, 18.5, 24.67, 30.83 -> 0, 6, 12, 18, 24, 30, then 37.
    assert_eq!(idx(s, 38, 0), vec![0, 6, 12, 18, 24, 30, 37]);
    // L = 7: exactly every frame.
    assert_eq!(idx(s, 7, 0), vec![0, 1, 2, 3, 4, 5, 6]);
    // L < T: L = 4, i*3/6 = 0, .5, 1, 1.5, 2, 2.5 -> 0,0,1,1,2,2 then 3.
    assert_eq!(idx(s, 4, 0), vec![0, 0, 1, 1, 2, 2, 3]);
    assert_eq!(idx(s, 1, 0), vec![0; 7]);
    // Fixed per video: the start is ignored.
    assert_eq!(idx(s, 38, 20), idx(s, 38, 0));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    assert_eq!(s.start(38, 0, &mut rng).unwrap(), 0);
}

#[test]
fn frameskip_matches_hand_table() {
    let s = Sampler::Frameskip { frames: 8, skip: 3 };
    // s, s+3, ..., s+21; >= L -> L-1.
    assert_eq!(idx(s, 40, 2), vec![2, 5, 8, 11, 14, 17, 20, 23]);
    assert_eq!(idx(s, 20, 5), vec![5, 8, 11, 14, 17, 19, 19, 19]);
    assert_eq!(idx(s, 20, 19), vec![19; 8]);
    assert_eq!(idx(s, 1, 0), vec![0; 8]);
    let s1 = Sampler::Frameskip { frames: 4, skip: 1 };
    assert_eq!(idx(s1, 3, 1), vec![1, 2, 2, 2]);
}

#[test]
fn random_starts_cover_the_inclusive_range() {
    // s uniform in [0, L-1] inclusive (Python random.randint(0, L-1)).
    let s = Sampler::Adaptive { frames: 8 };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut seen = [0usize; 5];
    for _ in 0..5000 {
        seen[s.start(5, 0, &mut rng).unwrap()] += 1;
    }
    for (v, &c) in seen.iter().enumerate() {
        assert!(
            (800..1200).contains(&c),
            "start {v} drawn {c} times of 5000"
        );
    }
    assert_eq!(s.start(1, 0, &mut rng).unwrap(), 0);
}

#[test]
fn uniform_below_is_unbiased_on_small_ranges() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut counts = [0u32; 3];
    for _ in 0..30000 {
        counts[uniform_below(&mut rng, 3) as usize] += 1;
    }
    for c in counts {
        assert!((9500..10500).contains(&c), "{counts:?}");
    }
    assert_eq!(uniform_below(&mut rng, 1), 0);
}

#[test]
fn invalid_configs_and_videos_are_refused() {
    assert_eq!(
        Sampler::Adaptive { frames: 1 }.indices(5, 0),
        Err(SamplerError::TooFewFrames {
            sampler: "adaptive",
            frames: 1
        })
    );
    assert_eq!(
        Sampler::Frameskip { frames: 8, skip: 0 }.validate(),
        Err(SamplerError::ZeroSkip)
    );
    assert_eq!(
        Sampler::Uniform { frames: 7 }.indices(0, 0),
        Err(SamplerError::EmptyVideo)
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert_eq!(
        Sampler::Adaptive { frames: 8 }.start(0, 0, &mut rng),
        Err(SamplerError::EmptyVideo)
    );
}

#[test]
fn names_and_serde_round_trip() {
    // A config's kind plus the model's clip length.
    assert_eq!(
        SamplerKind::Adaptive {}.with_frames(8).unwrap(),
        Sampler::Adaptive { frames: 8 }
    );
    assert_eq!(
        SamplerKind::Consecutive {}.with_frames(8).unwrap(),
        Sampler::Consecutive { frames: 8 }
    );
    assert_eq!(
        SamplerKind::Uniform {}.with_frames(7).unwrap(),
        Sampler::Uniform { frames: 7 }
    );
    assert_eq!(
        SamplerKind::Frameskip { skip: 4 }.with_frames(8).unwrap(),
        Sampler::Frameskip { frames: 8, skip: 4 }
    );
    assert!(matches!(
        SamplerKind::Uniform {}.with_frames(1),
        Err(SamplerError::TooFewFrames { frames: 1, .. })
    ));
    assert!(matches!(
        SamplerKind::Frameskip { skip: 0 }.with_frames(8),
        Err(SamplerError::ZeroSkip)
    ));
    let kind: SamplerKind = serde_json::from_str(r#"{"kind":"adaptive"}"#).unwrap();
    assert_eq!(kind, SamplerKind::Adaptive {});
    assert!(serde_json::from_str::<SamplerKind>(r#"{"kind":"adaptive","frames":8}"#).is_err());
    let json = serde_json::to_string(&Sampler::Frameskip { frames: 8, skip: 2 }).unwrap();
    assert_eq!(json, r#"{"kind":"frameskip","frames":8,"skip":2}"#);
    let back: Sampler = serde_json::from_str(&json).unwrap();
    assert_eq!(back, Sampler::Frameskip { frames: 8, skip: 2 });
    assert!(
        serde_json::from_str::<Sampler>(r#"{"kind":"adaptive","frames":8,"extra":1}"#).is_err()
    );
}

#[test]
fn item_index_maps_items_to_videos() {
    let lengths = [3, 0, 2, 4];
    let c = ItemIndex::new(&Sampler::Consecutive { frames: 8 }, &lengths);
    assert_eq!(c.len(), 9);
    let all: Vec<_> = (0..9).map(|i| c.locate(i).unwrap()).collect();
    assert_eq!(
        all,
        vec![
            (0, 0),
            (0, 1),
            (0, 2),
            (2, 0),
            (2, 1),
            (3, 0),
            (3, 1),
            (3, 2),
            (3, 3)
        ]
    );
    assert_eq!(c.locate(9), None);
    let a = ItemIndex::new(&Sampler::Adaptive { frames: 8 }, &lengths);
    assert_eq!(a.len(), 4);
    assert_eq!(a.locate(3), Some((3, 0)));
}
