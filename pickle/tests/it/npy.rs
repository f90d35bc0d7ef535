//! `.npy` parsing: hand-built numeric files of every header version, and Bridge's object-array `out.npy`.

use crate::common;

use std::sync::Arc;

use avdc_pickle::npy::{NpyError, parse_header};
use avdc_pickle::{ArrayData, ByteOrder, Limits, Value, load_file, load_npy_file};
use common::{CARROT, CARROT_DATED, bridge_npy, bridge_traj};

/// Writes an .npy the way numpy's `format.write_array_header_*` does: magic, version, length, padded dict.
fn npy(major: u8, header: &str, payload: &[u8]) -> Vec<u8> {
    let len_bytes = if major == 1 { 2 } else { 4 };
    let mut h = header.to_string();
    while !(6 + 2 + len_bytes + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.extend([major, 0]);
    if major == 1 {
        out.extend((h.len() as u16).to_le_bytes());
    } else {
        out.extend((h.len() as u32).to_le_bytes());
    }
    out.extend(h.as_bytes());
    out.extend(payload);
    out
}

fn arr(v: &Value) -> &avdc_pickle::NdArray {
    v.as_ndarray().unwrap()
}

#[test]
fn numeric_npy_all_versions_and_orders() {
    let vals: Vec<f64> = (0..6).map(|i| i as f64 * 0.5).collect();
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    for major in [1u8, 2, 3] {
        let f = npy(
            major,
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }",
            &le,
        );
        let h = parse_header(&f).unwrap();
        assert_eq!(
            (h.version.0, h.descr.as_str(), h.shape.as_slice()),
            (major, "<f8", &[2usize, 3][..])
        );
        let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
        assert_eq!(arr(&v).to_f64_vec().unwrap(), vals);
    }
    let f = npy(
        1,
        "{'descr': '>f8', 'fortran_order': False, 'shape': (6,), }",
        &be,
    );
    let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
    assert_eq!(arr(&v).dtype.byte_order, ByteOrder::Big);
    assert_eq!(arr(&v).to_f64_vec().unwrap(), vals);
    // Fortran order: memory holds column-major [[0,1,2],[3,4,5]] = 0,3,1,4,2,5; to_f64_vec returns C order.
    let fm: Vec<u8> = [0.0, 1.5, 0.5, 2.0, 1.0, 2.5f64]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let f = npy(
        1,
        "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3), }",
        &fm,
    );
    let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
    assert_eq!(arr(&v).to_f64_vec().unwrap(), vals);
    assert!(arr(&v).as_u8().is_err());
    // u1 borrows, i2 sign-extends, f2 widens.
    let f = npy(
        1,
        "{'descr': '|u1', 'fortran_order': False, 'shape': (2, 2), }",
        &[1, 2, 250, 4],
    );
    let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
    assert_eq!(arr(&v).as_u8().unwrap(), &[1, 2, 250, 4]);
    let f = npy(
        1,
        "{'descr': '<i2', 'fortran_order': False, 'shape': (2,), }",
        &[0xff, 0xff, 7, 0],
    );
    let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
    assert_eq!(arr(&v).to_i64_vec().unwrap(), [-1, 7]);
    // 0x3c00 = 1.0, 0xc000 = -2.0 in IEEE half.
    let f = npy(
        1,
        "{'descr': '<f2', 'fortran_order': False, 'shape': (2,), }",
        &[0x00, 0x3c, 0x00, 0xc0],
    );
    let v = avdc_pickle::npy::load(&f, &Limits::default()).unwrap();
    assert_eq!(arr(&v).to_f32_vec().unwrap(), [1.0, -2.0]);
}

#[test]
fn bad_npy_headers_are_typed_errors() {
    let good = npy(
        1,
        "{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }",
        &[0; 12],
    );
    assert_eq!(parse_header(b"\x93NUMP"), Err(NpyError::Magic));
    assert_eq!(parse_header(b"PK\x03\x04 not npy"), Err(NpyError::Magic));
    // Every cut inside the header is a truncation error, never a panic.
    let hlen = parse_header(&good).unwrap().data_offset;
    for cut in 6..hlen {
        match parse_header(&good[..cut]) {
            Err(NpyError::Truncated { .. }) => {}
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
    // A header length claiming 4 GiB in a short file.
    let mut huge = b"\x93NUMPY\x02\x00".to_vec();
    huge.extend(u32::MAX.to_le_bytes());
    huge.extend(b"{}");
    assert!(
        matches!(parse_header(&huge), Err(NpyError::Truncated { needed, .. }) if needed > 1 << 31)
    );
    let mut v9 = good.clone();
    v9[6] = 9;
    assert!(matches!(
        parse_header(&v9),
        Err(NpyError::Version { major: 9, .. })
    ));
    // A payload shorter than the shape needs.
    let short = npy(
        1,
        "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000,), }",
        &[0; 12],
    );
    assert!(matches!(
        avdc_pickle::npy::load(&short, &Limits::default()),
        Err(NpyError::Payload(_))
    ));
    for bad in [
        "{'descr': '<f4', 'shape': (3,), }",
        "{'descr': '<f4', 'fortran_order': False, 'shape': (-3,), }",
        "{'descr': '<f4', 'fortran_order': False, 'shape': (3,) ",
        "['descr']",
        "{'descr': 'zz', 'fortran_order': False, 'shape': (3,), }",
    ] {
        let f = npy(1, bad, &[0; 12]);
        let r = avdc_pickle::npy::load(&f, &Limits::default());
        assert!(matches!(r, Err(NpyError::Header(_))), "{bad}: {r:?}");
    }
}

#[test]
fn bridge_out_npy_object_array() {
    let p = bridge_npy(CARROT, "val");
    let h = parse_header(&std::fs::read(&p).unwrap()).unwrap();
    assert_eq!(
        (
            h.version,
            h.descr.as_str(),
            h.fortran_order,
            h.shape.as_slice()
        ),
        ((1, 0), "|O", false, &[1usize][..])
    );
    let v = load_npy_file(&p).unwrap();
    let a = arr(&v);
    assert_eq!(a.dtype.name, "O8");
    let trajs = a.objects().unwrap();
    assert_eq!(trajs.len(), 1);
    let t = &trajs[0];
    let keys: Vec<&str> = t
        .as_dict()
        .unwrap()
        .iter()
        .map(|(k, _)| k.as_str().unwrap())
        .collect();
    assert_eq!(
        keys,
        [
            "observations",
            "next_observations",
            "actions",
            "terminals",
            "language"
        ]
    );
    let obs = t.get("observations").unwrap().as_seq().unwrap();
    let next = t.get("next_observations").unwrap().as_seq().unwrap();
    // Latency shift (dated 2021-07-21 < 2021-07-23): 8 transitions, not 9.
    assert_eq!((obs.len(), next.len()), (8, 8));
    let img = arr(obs[0].get("images0").unwrap());
    assert_eq!(
        (img.dtype.name.as_str(), img.shape.as_slice()),
        ("u1", &[48usize, 48, 3][..])
    );
    // next_observations[t] holds the same frame objects as observations[t+1] (BINGET in the pickle):
    // the payload is shared, not copied.
    for tt in 0..7 {
        for view in ["images0", "images1", "images2"] {
            let (ArrayData::Raw(x), ArrayData::Raw(y)) = (
                &arr(obs[tt + 1].get(view).unwrap()).data,
                &arr(next[tt].get(view).unwrap()).data,
            ) else {
                panic!("raw arrays")
            };
            assert!(Arc::ptr_eq(x, y), "frame {tt} {view} copied");
        }
    }
    assert_eq!(
        t.get("language").unwrap().as_seq().unwrap(),
        [Value::Str("put carrot on plate".into())]
    );
    // Cross-file check against the raw trajectory it came from (episodes.csv: raw traj3 -> val/out.npy index 0):
    // observations[i] = raw step i+1 and actions = policy_out[:-1].
    let raw = bridge_traj(CARROT, CARROT_DATED, 3);
    let full = load_file(raw.join("obs_dict.pkl")).unwrap();
    let full = arr(full.get("full_state").unwrap()).to_f64_vec().unwrap();
    for (i, o) in obs.iter().enumerate() {
        let s = arr(o.get("state").unwrap()).to_f64_vec().unwrap();
        assert_eq!(s, full[(i + 1) * 7..(i + 2) * 7], "state {i}");
    }
    let pol = load_file(raw.join("policy_out.pkl")).unwrap();
    let pol = pol.as_seq().unwrap();
    let acts = t.get("actions").unwrap().as_seq().unwrap();
    assert_eq!(acts.len(), 8);
    for (i, a) in acts.iter().enumerate() {
        assert_eq!(
            arr(a).to_f64_vec().unwrap(),
            arr(pol[i].get("actions").unwrap()).to_f64_vec().unwrap()
        );
    }
}
