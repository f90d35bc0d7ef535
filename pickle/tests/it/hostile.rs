//! Malformed and hostile pickles: every failure is a typed error naming the opcode/offset, never a panic, a hang
//! or a huge allocation. Fuzz-ish passes run over truncated and garbled versions of the real fixture files.

use crate::common;

use avdc_pickle::{Limits, PickleError, Value, load, load_with};
use common::{CARROT, CARROT_DATED, bridge_npy, bridge_traj};

fn fixtures() -> Vec<(String, Vec<u8>)> {
    let traj = bridge_traj(CARROT, CARROT_DATED, 0);
    let mut out: Vec<(String, Vec<u8>)> = ["obs_dict.pkl", "policy_out.pkl", "agent_data.pkl"]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(traj.join(f)).unwrap()))
        .collect();
    out.push((
        "action.pkl".into(),
        std::fs::read(common::data(
            "metaworld-avdc/metaworld_dataset/assembly/corner/000/action.pkl",
        ))
        .unwrap(),
    ));
    // The pickle inside out.npy (protocol 3, GLOBAL text opcodes, LONG_BINPUT).
    let npy = std::fs::read(bridge_npy(CARROT, "val")).unwrap();
    let off = avdc_pickle::npy::parse_header(&npy).unwrap().data_offset;
    out.push(("out.npy pickle".into(), npy[off..].to_vec()));
    out
}

#[test]
fn every_truncation_of_real_files_is_an_error() {
    for (name, bytes) in fixtures() {
        assert!(load(&bytes).is_ok(), "{name} loads whole");
        // Every prefix of the small files; a stride through the big one.
        let step = (bytes.len() / 3000).max(1);
        for cut in (0..bytes.len()).step_by(step) {
            let r = load(&bytes[..cut]);
            assert!(r.is_err(), "{name} cut at {cut} loaded: {r:?}");
        }
    }
}

#[test]
fn garbled_real_files_never_panic() {
    // Deterministic xorshift, so a failure is reproducible.
    let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let limits = Limits {
        max_values: 1 << 20,
        max_copied_bytes: 1 << 24,
        ..Limits::default()
    };
    let mut errors = 0;
    let mut runs = 0;
    for (_, bytes) in fixtures() {
        for _ in 0..300 {
            let mut b = bytes.clone();
            for _ in 0..(1 + next() % 4) {
                let i = (next() as usize) % b.len();
                b[i] = next() as u8;
            }
            // Must return (Ok or Err) without panicking; the result tree stays bounded by the limits.
            if load_with(&b, &limits).is_err() {
                errors += 1;
            }
            runs += 1;
        }
    }
    assert!(
        errors > 0 && runs == 1500,
        "garbling must be detected at least sometimes ({errors}/{runs})"
    );
}

#[test]
fn huge_declared_lengths_fail_without_allocating() {
    // BINUNICODE claiming 4 GiB, BINBYTES8 claiming 10^9, LONG4 claiming 2 GiB, FRAME claiming 10^9.
    let cases: Vec<Vec<u8>> = vec![
        [&b"\x80\x04X"[..], &u32::MAX.to_le_bytes(), b"abc."].concat(),
        [
            &b"\x80\x04\x8e"[..],
            &1_000_000_000u64.to_le_bytes(),
            b"abc.",
        ]
        .concat(),
        [&b"\x80\x04\x8d"[..], &u64::MAX.to_le_bytes(), b"."].concat(),
        [&b"\x80\x02\x8b"[..], &0x7fff_ffffu32.to_le_bytes(), b"."].concat(),
        [&b"\x80\x04\x95"[..], &1_000_000_000u64.to_le_bytes(), b"N."].concat(),
        [&b"\x80\x03T"[..], &0x7fff_fff0u32.to_le_bytes(), b"x."].concat(),
    ];
    for c in cases {
        match load(&c) {
            Err(PickleError::Truncated {
                needed,
                available,
                offset,
                ..
            }) => {
                assert!(
                    needed >= 1_000_000_000 && available < 10 && offset == 2,
                    "{c:?}"
                );
            }
            other => panic!("{c:?}: {other:?}"),
        }
    }
    // Negative BINSTRING length.
    let c = [&b"\x80\x02T"[..], &(-5i32).to_le_bytes(), b"."].concat();
    assert!(matches!(
        load(&c),
        Err(PickleError::Invalid {
            opcode: "BINSTRING",
            ..
        })
    ));
}

#[test]
fn unknown_opcode_names_byte_and_offset() {
    let e = load(b"\x80\x04N\xff.").unwrap_err();
    assert_eq!(
        e,
        PickleError::UnknownOpcode {
            opcode: 0xff,
            offset: 3
        }
    );
    assert!(
        e.to_string().contains("0xff") && e.to_string().contains("byte 3"),
        "{e}"
    );
    // 'z' is not an opcode either.
    assert!(matches!(
        load(b"(z."),
        Err(PickleError::UnknownOpcode {
            opcode: b'z',
            offset: 1
        })
    ));
}

#[test]
fn structural_errors_are_typed() {
    assert!(matches!(load(b""), Err(PickleError::NoStop { offset: 0 })));
    assert!(matches!(
        load(b"\x80\x04N"),
        Err(PickleError::NoStop { offset: 3 })
    ));
    assert!(matches!(
        load(b"."),
        Err(PickleError::StackUnderflow { opcode: "STOP", .. })
    ));
    assert!(matches!(
        load(b"Nt."),
        Err(PickleError::NoMark {
            opcode: "TUPLE",
            ..
        })
    ));
    assert!(matches!(
        load(b"h\x07."),
        Err(PickleError::MissingMemo { index: 7, .. })
    ));
    assert!(matches!(
        load(b"(\x85."),
        Err(PickleError::UnexpectedMark {
            opcode: "TUPLE1",
            ..
        })
    ));
    assert!(matches!(
        load(b"NNa."),
        Err(PickleError::Type {
            opcode: "APPEND",
            expected: "list",
            ..
        })
    ));
    assert!(matches!(
        load(b"\x80\x09N."),
        Err(PickleError::Invalid {
            opcode: "PROTO",
            ..
        })
    ));
    // Invalid UTF-8 in SHORT_BINUNICODE.
    assert!(matches!(
        load(b"\x8c\x02\xff\xfe."),
        Err(PickleError::Invalid {
            opcode: "SHORT_BINUNICODE",
            ..
        })
    ));
    // An array whose payload does not match shape x itemsize.
    let bad_array = b"\x80\x04cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85C\x01b\x87R\
(K\x01K\x03\x85cnumpy\ndtype\n\x8c\x02f8\x89\x88\x87R(K\x03\x8c\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\
\x89C\x08\x00\x00\x00\x00\x00\x00\xf0?tb.";
    assert!(
        matches!(load(bad_array), Err(PickleError::Array { .. })),
        "{:?}",
        load(bad_array)
    );
    // _reconstruct without BUILD.
    let unbuilt = b"cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85C\x01b\x87R.";
    assert!(matches!(load(unbuilt), Err(PickleError::Invalid { .. })));
}

#[test]
fn recursion_and_expansion_are_bounded() {
    // l = []; l.append(l)
    assert_eq!(load(b"]\x94h\x00a."), Err(PickleError::Recursive));
    // 100 nested lists: deeper than max_depth 50.
    let mut deep = b"\x80\x04".to_vec();
    deep.extend(std::iter::repeat_n(b'(', 100));
    deep.push(b'N');
    deep.extend(std::iter::repeat_n(b'l', 100));
    deep.push(b'.');
    let lim = Limits {
        max_depth: 50,
        ..Limits::default()
    };
    assert!(matches!(
        load_with(&deep, &lim),
        Err(PickleError::Limit {
            what: "nesting depth",
            ..
        })
    ));
    assert!(
        load(&deep).is_ok(),
        "100 levels are within the default depth"
    );
    // Billion laughs: x0 = 'ha'; x_{i+1} = [x_i, x_i] (memo), 60 levels = 2^60 leaves.
    let mut b = b"\x80\x04\x8c\x02ha\x94".to_vec();
    for i in 0..60u32 {
        b.extend(b"h");
        b.push(i as u8);
        b.extend(b"h");
        b.push(i as u8);
        b.extend(b"\x86\x94");
    }
    b.push(b'.');
    assert!(matches!(
        load(&b),
        Err(PickleError::Limit {
            what: "result value count",
            ..
        })
    ));
    // Text expansion: one 64 KiB string referenced 2^12 times (256 MiB) against an 8 MiB budget.
    let mut t = b"\x80\x04X".to_vec();
    t.extend((1u32 << 16).to_le_bytes());
    t.extend(std::iter::repeat_n(b'a', 1 << 16));
    t.push(0x94);
    for i in 0..12u32 {
        t.extend([b'h', i as u8, b'h', i as u8, 0x86, 0x94]);
    }
    t.push(b'.');
    let lim = Limits {
        max_copied_bytes: 8 << 20,
        ..Limits::default()
    };
    assert!(matches!(
        load_with(&t, &lim),
        Err(PickleError::Limit {
            what: "copied text bytes",
            ..
        })
    ));
}

#[test]
fn stack_and_memo_limits() {
    let lim = Limits {
        max_stack: 1000,
        max_memo: 10,
        ..Limits::default()
    };
    let many = [vec![b'N'; 2000], vec![b'.']].concat();
    assert!(matches!(
        load_with(&many, &lim),
        Err(PickleError::Limit { what: "stack", .. })
    ));
    let mut memo = b"N".to_vec();
    for i in 0..20u8 {
        memo.extend([b'q', i]);
    }
    memo.push(b'.');
    assert!(matches!(
        load_with(&memo, &lim),
        Err(PickleError::Limit { what: "memo", .. })
    ));
    // A huge LONG_BINPUT index does not allocate a huge memo.
    assert_eq!(
        load(b"Nr\xff\xff\xff\xff0j\xff\xff\xff\xff."),
        Ok(Value::None)
    );
}

#[test]
fn protocol_0_and_2_forms() {
    // pickle.dumps({'a': [1, 2.5, 'x', None, True]}, protocol=0)
    let p0 = b"(dp0\nVa\np1\n(lp2\nI1\naF2.5\naVx\np3\naNaI01\nas.";
    let v = load(p0).unwrap();
    assert_eq!(
        v.get("a").unwrap().as_seq().unwrap(),
        [
            Value::Int(1),
            Value::Float(2.5),
            Value::Str("x".into()),
            Value::None,
            Value::Bool(true)
        ]
    );
    // Python 2 STRING with escapes, LONG, and protocol-2 bytes via _codecs.encode(u'\xff\x00', 'latin1').
    assert_eq!(
        load(b"S'a\\nb\\x41'\n.").unwrap(),
        Value::Str("a\nbA".into())
    );
    assert_eq!(load(b"L12345678901L\n.").unwrap(), Value::Int(12345678901));
    let enc =
        b"\x80\x02c_codecs\nencode\nX\x04\x00\x00\x00\xc3\xbf\x00\x00X\x06\x00\x00\x00latin1\x86R.";
    assert_eq!(load(enc).unwrap(), Value::Bytes(vec![0xff, 0, 0].into()));
    // LONG1 of 2^63 (9 bytes) is a BigInt; LONG1 -1 is an Int.
    assert_eq!(load(b"\x8a\x01\xff.").unwrap(), Value::Int(-1));
    assert!(matches!(
        load(b"\x8a\x09\x00\x00\x00\x00\x00\x00\x00\x80\x00.").unwrap(),
        Value::BigInt(_)
    ));
    // A key set twice: both pairs are kept, lookups see the last value (as Python's dict would hold).
    let d = load(b"}(K\x01K\x02K\x01K\x03u.").unwrap();
    assert_eq!(d.as_dict().unwrap().len(), 2);
    assert_eq!(d.get_int(1), Some(&Value::Int(3)));
    // An unknown global is an opaque object, never a call: os.system('x').
    let v = load(b"cos\nsystem\n(Vx\ntR.").unwrap();
    assert!(matches!(v, Value::Object { module, name, .. } if module == "os" && name == "system"));
}
