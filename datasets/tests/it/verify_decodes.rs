//! `codec::verify_decodes` (ingest's check of source frames kept as they are) must accept exactly what a full
//! decode (`codec::decode_rgb8`) accepts: tested on valid images of every PNG colour type ingest may meet, on a
//! real Meta-World frame, and on truncations and single-byte corruptions at every region of the file.

use std::io::Cursor;

use avdc_datasets::codec::{decode_rgb8, encode_jpeg, encode_png, verify_decodes};
use image::{DynamicImage, ImageFormat, RgbImage};

fn pattern(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 7 + y) as u8, (y * 13) as u8, ((x ^ y) * 3) as u8])
    })
}

fn png_of(img: DynamicImage) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, ImageFormat::Png).unwrap();
    out.into_inner()
}

fn agree(bytes: &[u8], what: &str) {
    let full = decode_rgb8(bytes);
    let check = verify_decodes(bytes);
    assert_eq!(
        check.is_ok(),
        full.is_ok(),
        "{what}: verify_decodes says {check:?}, decode_rgb8 says {:?}",
        full.as_ref().map(|i| i.dimensions())
    );
}

#[test]
fn valid_images_of_each_colour_type_verify() {
    let rgb = pattern(37, 23);
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("rgb8 (our encoder)", encode_png(&rgb).unwrap()),
        ("rgb8", png_of(DynamicImage::ImageRgb8(rgb.clone()))),
        (
            "rgba8",
            png_of(DynamicImage::ImageRgb8(rgb.clone()).to_rgba8().into()),
        ),
        (
            "grey8",
            png_of(DynamicImage::ImageRgb8(rgb.clone()).to_luma8().into()),
        ),
        (
            "rgb16",
            png_of(DynamicImage::ImageRgb8(rgb.clone()).to_rgb16().into()),
        ),
        ("jpeg", encode_jpeg(&rgb, 90).unwrap()),
    ];
    // Larger than the png crate's default 64 MiB decode limit (5000x4500x3 = 67.5 MB), well within ours.
    let big = RgbImage::from_pixel(5000, 4500, image::Rgb([40, 90, 160]));
    let cases = [
        cases,
        vec![("rgb8 over png's default limit", encode_png(&big).unwrap())],
    ]
    .concat();
    for (what, bytes) in &cases {
        verify_decodes(bytes).unwrap_or_else(|e| panic!("{what}: {e}"));
        agree(bytes, what);
    }
    // A real source frame (Meta-World, 320x240 RGB PNG as the sample data holds them).
    let frame =
        avdc_testdata::data("metaworld-avdc-dense/metaworld_dataset/door-open/corner/000/00.png");
    let bytes = std::fs::read(&frame).unwrap_or_else(|e| panic!("{}: {e}", frame.display()));
    verify_decodes(&bytes).unwrap();
}

#[test]
fn damaged_pngs_fail_exactly_when_a_full_decode_fails() {
    let good = encode_png(&pattern(64, 48)).unwrap();
    let n = good.len();
    // Truncations inside the signature, the header and the image data fail; inside the 12-byte IEND chunk
    // (after the last image byte) neither decoder looks, so both pass.
    for keep in [4, 20, 40, n / 3, n / 2, n - 30, n - 13, n - 1] {
        let cut = &good[..keep];
        if keep < n - 12 {
            assert!(
                verify_decodes(cut).is_err(),
                "truncated to {keep} of {n} bytes passed"
            );
        }
        agree(cut, &format!("truncated to {keep}"));
    }
    // One byte flipped at positions spread over the whole file (header, IDAT payload, CRCs, IEND).
    let mut failures = 0;
    for pos in (0..n).step_by((n / 97).max(1)) {
        let mut bad = good.clone();
        bad[pos] ^= 0x5a;
        agree(&bad, &format!("byte {pos} of {n} flipped"));
        failures += usize::from(verify_decodes(&bad).is_err());
    }
    assert!(failures > 50, "only {failures} corruptions were caught");
}

/// JPEG frames decode in strict mode (a truncated or garbled one is an error, never a picture padded with grey):
/// every kind of valid file cameras and tools write must still decode, to the pixels the `image` crate's own
/// (lenient) decode gives, and each cut in half must fail. The files are made by
/// `testdata/jpeg/make_jpegs.py` (Pillow): baseline 4:2:0 and 4:4:4, progressive, optimised Huffman tables,
/// restart markers, grayscale, CMYK.
#[test]
fn strict_jpeg_decoding_accepts_every_valid_kind_and_refuses_each_truncation() {
    let dir = avdc_testdata::repo_root().join("testdata/jpeg");
    let mut seen = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().and_then(|x| x.to_str()) != Some("jpg") {
            continue;
        }
        let name = path.display();
        let bytes = std::fs::read(&path).unwrap();
        let ours = decode_rgb8(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        verify_decodes(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        let lenient = image::load_from_memory_with_format(&bytes, ImageFormat::Jpeg)
            .unwrap()
            .to_rgb8();
        assert_eq!((ours.width(), ours.height()), (48, 32), "{name}");
        assert!(ours == lenient, "{name}: strict and lenient decodes differ");
        let cut = &bytes[..bytes.len() / 2];
        assert!(decode_rgb8(cut).is_err(), "{name} cut in half decoded");
        assert!(verify_decodes(cut).is_err(), "{name} cut in half verified");
        seen += 1;
    }
    assert_eq!(
        seen,
        7,
        "{}: the seven files of make_jpegs.py",
        dir.display()
    );
}
