//! Preprocessing: PIL-exact bilinear resize, AVDC's crops, channel-major [0, 1] output.

use crate::loader_support::avdc;
use avdc_datasets::transform::{
    CropChoice, Preprocess, RgbView, Scratch, Size, TransformError, preprocess_image,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use sha2::{Digest, Sha256};

/// The synthetic test image used for the Pillow references below:
/// `v(x, y, c) = (x*37 + y*91 + c*53 + x*y*7) % 256`.
fn synthetic(w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                out.push(((x * 37 + y * 91 + c * 53 + x * y * 7) % 256) as u8);
            }
        }
    }
    out
}

fn resize(src: &[u8], w: usize, h: usize, ow: u32, oh: u32) -> Vec<u8> {
    let pre = Preprocess {
        resize: Some(Size::new(ow, oh)),
        ..Preprocess::default()
    };
    let geom = pre
        .geometry(w as u32, h as u32, CropChoice::Center)
        .unwrap();
    geom.frame_to_rgb8(RgbView::packed(src, w, h).unwrap(), &mut Scratch::default())
        .unwrap()
}

#[test]
fn resize_matches_hand_computed_pil_bilinear() {
    // Downscale 4 -> 2 (scale 2, so the triangle is widened to support 2):
    //   out 0: centre 1.0, taps x = 0..3, weights f(-0.25), f(0.25), f(0.75) = .75, .75, .25 -> /1.75
    //          = 3/7, 3/7, 1/7;  R = 0·3/7 + 100·3/7 + 200·1/7 = 71.43 -> 71
    //   out 1: centre 3.0, taps x = 1..4, weights 1/7, 3/7, 3/7; R = 100/7 + 600/7 + 765/7 = 209.29 -> 209
    // Fixed point (22 bits): 3/7 -> 1797559, 1/7 -> 599186; out = (2^21 + Σ p·w) >> 22.
    // Pillow 13: Image.new('RGB',(4,1)) with (0,10,0),(100,20,0),(200,30,0),(255,40,0) .resize((2,1), BILINEAR)
    //   == [(71, 17, 0), (209, 33, 0)].
    let src = [0, 10, 0, 100, 20, 0, 200, 30, 0, 255, 40, 0];
    assert_eq!(resize(&src, 4, 1, 2, 1), vec![71, 17, 0, 209, 33, 0]);
    // Upscale 2 -> 4 (support 1): out 1 = .75·p0 + .25·p1, out 2 = .25·p0 + .75·p1, ends copy.
    //   R: [0, 25.0 (+.5 -> 25), 75, 100]; G: 10, 12.5 + .5 -> 13 exactly, 17.5 + .5 -> 18, 20.
    // Pillow 13: (0,10,7),(100,20,9) .resize((4,1)) == [(0,10,7),(25,13,8),(75,18,9),(100,20,9)].
    let src = [0, 10, 7, 100, 20, 9];
    assert_eq!(
        resize(&src, 2, 1, 4, 1),
        vec![0, 10, 7, 25, 13, 8, 75, 18, 9, 100, 20, 9]
    );
}

#[test]
fn resize_matches_pillow_on_2d_cases() {
    // Reference: Pillow 13.0.0,
    //   im = Image.new('RGB', (w, h)); im.putdata([v(x, y, c) ...]); list(im.resize((ow, oh), Image.BILINEAR).tobytes())
    // with v from `synthetic`.
    let a = resize(&synthetic(9, 7), 9, 7, 4, 3);
    assert_eq!(
        a,
        vec![
            103, 132, 143, 123, 127, 146, 127, 138, 130, 105, 129, 140, 119, 134, 130, 140, 140,
            132, 141, 135, 126, 135, 125, 121, 112, 154, 125, 120, 134, 110, 147, 136, 118, 121,
            144, 116
        ]
    );
    // Upscaling the width while downscaling the height. Pillow <= 12 (AVDC's era) always runs the horizontal pass
    // first, which is what we do: reference `im.resize((7, 4), BILINEAR).resize((7, 3), BILINEAR)` (each call is a
    // single pass, so this is exactly horizontal-then-vertical).
    let pillow_h_first = vec![
        27, 80, 133, 49, 102, 155, 78, 131, 162, 105, 158, 135, 133, 131, 162, 128, 138, 191, 107,
        160, 213, 137, 190, 115, 164, 144, 142, 161, 123, 139, 104, 157, 82, 137, 99, 115, 117, 97,
        150, 71, 124, 177, 66, 119, 96, 98, 107, 128, 117, 115, 168, 102, 155, 208, 141, 194, 120,
        182, 158, 108, 213, 87, 140,
    ];
    // Pillow 13 (PR python-pillow/Pillow#9549) runs the vertical pass first when the height shrinks much more than
    // the width; its direct `im.resize((7, 3), BILINEAR)` differs from the above by at most 1 level:
    let pillow13_direct: [u8; 63] = [
        27, 80, 133, 49, 102, 155, 77, 130, 161, 105, 158, 135, 134, 132, 163, 129, 138, 191, 107,
        160, 213, 137, 190, 115, 164, 144, 142, 161, 123, 139, 104, 157, 82, 138, 99, 116, 117, 97,
        150, 71, 124, 177, 66, 119, 96, 98, 108, 128, 116, 115, 168, 102, 155, 208, 141, 194, 119,
        181, 157, 108, 213, 87, 140,
    ];
    let b = resize(&synthetic(5, 4), 5, 4, 7, 3);
    assert_eq!(b, pillow_h_first);
    assert!(
        b.iter()
            .zip(pillow13_direct)
            .all(|(&a, p)| (i32::from(a) - i32::from(p)).abs() <= 1)
    );
}

#[test]
fn resize_matches_pillow_at_dataset_sizes() {
    // sha256 of Pillow 13.0.0's `im.resize((ow, oh), Image.BILINEAR).tobytes()` for `synthetic(w, h)` (identical to
    // the two-pass `im.resize((ow, h)).resize((ow, oh))`, i.e. to Pillow <= 12, for these sizes):
    // Bridge 128x128 -> 64x48 (torchvision Resize((48, 64))), 320x240 -> 64x48, 48x48 -> 64x48 (the Bridge numpy
    // converter's 48 px frames), and 160x120 -> 128x128.
    for (w, h, ow, oh, sha) in [
        (
            128,
            128,
            64,
            48,
            "bf7a983489b29e8b2871e684a66e0815aed59a7285d107697fed6a49cb144e14",
        ),
        (
            320,
            240,
            64,
            48,
            "7d67a1fe9632bd53fc45774968d089e932ac3b2e53229a56b85024d3be290f86",
        ),
        (
            48,
            48,
            64,
            48,
            "4dacc3b5800e3f71a7d32fcda25c10bb5a157279eb32e316b1d60b5f97e10a60",
        ),
        (
            160,
            120,
            128,
            128,
            "4f18814ad9b89a8412e5f470c68bb36d4975141d1797119a46142fa21261d0db",
        ),
    ] {
        let out = resize(&synthetic(w, h), w, h, ow, oh);
        assert_eq!(
            hex::encode(Sha256::digest(&out)),
            sha,
            "{w}x{h} -> {ow}x{oh}"
        );
    }
}

#[test]
fn same_size_resize_is_identity() {
    let src = synthetic(6, 5);
    assert_eq!(resize(&src, 6, 5, 6, 5), src);
}

#[test]
fn metaworld_crops_follow_avdc() {
    let mw = avdc::metaworld_preprocess();
    // CenterCrop 160 of 320x240 at (80, 40), then RandomCrop 128 with x, y in 0..=32: net x in [80, 112], y in [40, 72].
    let centre = mw.geometry(320, 240, CropChoice::Center).unwrap();
    assert_eq!(centre.window, (96, 56, Size::new(128, 128)));
    assert_eq!(centre.output, Size::new(128, 128));
    // The centred window is the non-DA / inference crop: CenterCrop 128 of 320x240 at ((320-128)/2, (240-128)/2).
    assert_eq!(
        avdc::metaworld_center_preprocess()
            .geometry(320, 240, CropChoice::Center)
            .unwrap()
            .window,
        centre.window
    );
    assert_eq!(
        mw.geometry(320, 240, CropChoice::Offset(0, 0))
            .unwrap()
            .window
            .0,
        80
    );
    assert_eq!(
        mw.geometry(320, 240, CropChoice::Offset(32, 32))
            .unwrap()
            .window,
        (112, 72, Size::new(128, 128))
    );
    // Offsets beyond the range are clamped.
    assert_eq!(
        mw.geometry(320, 240, CropChoice::Offset(99, 99))
            .unwrap()
            .window,
        (112, 72, Size::new(128, 128))
    );
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut xs, mut ys) = (
        std::collections::BTreeSet::new(),
        std::collections::BTreeSet::new(),
    );
    for _ in 0..4000 {
        let g = mw.draw_geometry(320, 240, &mut rng).unwrap();
        xs.insert(g.window.0);
        ys.insert(g.window.1);
    }
    assert_eq!(xs, (80..=112).collect());
    assert_eq!(ys, (40..=72).collect());
}

#[test]
fn center_crop_rounds_half_to_even_like_python() {
    // torchvision: int(round((in - out) / 2)); Python rounds 0.5 -> 0, 1.5 -> 2, 2.5 -> 2, 3.5 -> 4.
    for (input, expected) in [(3u32, 0u32), (5, 2), (7, 2), (9, 4), (6, 2)] {
        let p = Preprocess {
            center_crop: Some(Size::new(2, 2)),
            ..Preprocess::default()
        };
        let g = p.geometry(input, input, CropChoice::Center).unwrap();
        assert_eq!(
            (g.window.0, g.window.1),
            (expected, expected),
            "crop 2 from {input}"
        );
    }
}

#[test]
fn output_is_channel_major_and_scaled_to_unit() {
    let (w, h) = (6usize, 5usize);
    let src = synthetic(w, h);
    let p = Preprocess {
        center_crop: Some(Size::new(4, 3)),
        ..Preprocess::default()
    };
    let (out, size) = preprocess_image(&p, RgbView::packed(&src, w, h).unwrap()).unwrap();
    assert_eq!(size, Size::new(4, 3));
    // Window at (1, 1): value [c, y, x] = v(x + 1, y + 1, c) / 255, exactly ToTensor's float32 division.
    for c in 0..3 {
        for y in 0..3 {
            for x in 0..4 {
                let v = src[((y + 1) * w + (x + 1)) * 3 + c];
                assert_eq!(out[(c * 3 + y) * 4 + x], v as f32 / 255.0);
            }
        }
    }
    assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
}

#[test]
fn bad_geometry_is_a_typed_error() {
    let p = Preprocess {
        center_crop: Some(Size::new(400, 10)),
        ..Preprocess::default()
    };
    assert!(matches!(
        p.geometry(320, 240, CropChoice::Center),
        Err(TransformError::CropTooLarge {
            step: "center_crop",
            ..
        })
    ));
    let z = Preprocess {
        resize: Some(Size::new(0, 10)),
        ..Preprocess::default()
    };
    assert!(matches!(
        z.geometry(320, 240, CropChoice::Center),
        Err(TransformError::ZeroSize { step: "resize", .. })
    ));
    let g = avdc::bridge_preprocess()
        .geometry(8, 8, CropChoice::Center)
        .unwrap();
    let small = vec![0u8; 4 * 4 * 3];
    let mut out = vec![0f32; g.frame_len()];
    let err = g.frame_to_chw(
        RgbView::packed(&small, 4, 4).unwrap(),
        &mut out,
        &mut Scratch::default(),
    );
    assert!(matches!(err, Err(TransformError::FrameSize { .. })));
}

#[test]
fn presets_are_serde_with_unknown_keys_refused() {
    let json = serde_json::to_string(&avdc::metaworld_preprocess()).unwrap();
    assert_eq!(
        serde_json::from_str::<Preprocess>(&json).unwrap(),
        avdc::metaworld_preprocess()
    );
    let bridge: Preprocess =
        serde_json::from_str(r#"{"resize": {"width": 64, "height": 48}}"#).unwrap();
    assert_eq!(bridge, avdc::bridge_preprocess());
    assert!(
        serde_json::from_str::<Preprocess>(
            r#"{"resize": {"width": 64, "height": 48}, "flip": true}"#
        )
        .is_err()
    );
    assert!(serde_json::from_str::<Preprocess>(r#"{"resize": {"width": 64, "h": 48}}"#).is_err());
}
