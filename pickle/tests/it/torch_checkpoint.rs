//! The micro AVDC checkpoint `avdc-checkpoint/model-1.pt` (written by AVDC's own `Trainer.save`) against its
//! README, `meta.json`, `outputs.safetensors` and the diffusion schedule golden file.

use crate::common;

use avdc_pickle::torch::TorchCheckpoint;
use avdc_pickle::{TorchDtype, Value};
use safetensors::SafeTensors;

fn open() -> TorchCheckpoint {
    TorchCheckpoint::open(common::golden("avdc-checkpoint/model-1.pt")).unwrap()
}

/// `avdc-checkpoint/meta.json`: the counts, names and values the tests compare with (README "Top-level dict",
/// "Zip container", "Pickle"), so that another fixture of the same layout is checked against its own.
fn meta() -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(common::golden("avdc-checkpoint/meta.json")).unwrap(),
    )
    .unwrap()
}

fn n(v: &serde_json::Value, what: &str) -> usize {
    v.as_u64()
        .unwrap_or_else(|| panic!("meta.json {what}: expected an integer, found {v}")) as usize
}

/// meta.json `top_level.step` is written `"int 130"`; `ema_state.step` is `[130]`.
fn saved_step(meta: &serde_json::Value) -> i64 {
    let step = meta["ema_state"]["step"][0]
        .as_i64()
        .expect("meta.json ema_state.step");
    assert_eq!(
        meta["top_level"]["step"].as_str(),
        Some(format!("int {step}").as_str()),
        "meta.json top_level.step vs ema_state.step"
    );
    step
}

/// The opt index of `name` (meta.json `unet_params` rows: [index, name, shape]).
fn opt_index(meta: &serde_json::Value, name: &str) -> i64 {
    meta["unet_params"]
        .as_array()
        .expect("meta.json unet_params")
        .iter()
        .find(|r| r[1] == name)
        .unwrap_or_else(|| panic!("meta.json unet_params lacks {name}"))[0]
        .as_i64()
        .unwrap()
}

fn st_f32(st: &SafeTensors, name: &str) -> Vec<f32> {
    let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
    t.data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn zip_layout_and_top_level() {
    let ck = open();
    let meta = meta();
    let zip = &meta["zip"];
    let pk = &meta["pickle"];
    // README: meta.json zip.n_members (779) stored members under one root folder zip.root (`model-1/`),
    // payloads 64-byte aligned, ZIP64 EOCD.
    let root = zip["root"].as_str().expect("meta.json zip.root");
    assert_eq!(
        ck.index.entries.len(),
        n(&zip["n_members"], "zip.n_members")
    );
    assert_eq!(ck.archive_root, root);
    assert!(!ck.big_endian);
    assert!(
        ck.index
            .entries
            .iter()
            .all(|e| e.method == 0 && e.name.starts_with(&format!("{root}/")))
    );
    for e in ck
        .index
        .entries
        .iter()
        .filter(|e| e.name.starts_with(&format!("{root}/data/")))
    {
        assert_eq!(
            e.data_offset % 64,
            0,
            "{} payload at {}",
            e.name,
            e.data_offset
        );
    }
    assert_eq!(
        ck.index.get(&format!("{root}/data.pkl")).unwrap().size,
        n(&zip["data_pkl_bytes"], "zip.data_pkl_bytes") as u64
    );
    // pickle.n_unique_storages (773) distinct storages: storage_types (772 FloatStorage + 1 LongStorage), all at
    // the locations of pickle.locations ("cpu").
    assert_eq!(
        ck.storages.len(),
        n(&pk["n_unique_storages"], "pickle.n_unique_storages")
    );
    let types = pk["storage_types"]
        .as_object()
        .expect("meta.json pickle.storage_types");
    for (class, dtype) in [
        ("torch.FloatStorage", TorchDtype::F32),
        ("torch.LongStorage", TorchDtype::I64),
    ] {
        let want = types.get(class).map_or(0, |v| n(v, class));
        assert_eq!(
            ck.storages.values().filter(|s| s.dtype == dtype).count(),
            want,
            "{class}"
        );
    }
    let locations = pk["locations"]
        .as_object()
        .expect("meta.json pickle.locations");
    for (loc, count) in locations {
        assert_eq!(
            ck.storages.values().filter(|s| &s.location == loc).count(),
            n(count, loc),
            "storages at {loc}"
        );
    }
    let keys: Vec<&str> = ck
        .root
        .as_dict()
        .unwrap()
        .iter()
        .map(|(k, _)| k.as_str().unwrap())
        .collect();
    assert_eq!(keys, ["step", "model", "opt", "ema", "scaler", "version"]);
    let step = saved_step(&meta);
    assert_eq!(ck.root.get("step"), Some(&Value::Int(step)));
    assert_eq!(
        ck.root.get("version").and_then(Value::as_str),
        meta["top_level"]["version"].as_str()
    );
    let scaler = ck.root.get("scaler").unwrap();
    let want_scaler = &meta["top_level"]["scaler"];
    assert_eq!(
        scaler.get("scale"),
        Some(&Value::Float(want_scaler["scale"].as_f64().unwrap()))
    );
    assert_eq!(
        scaler.get("_growth_tracker"),
        Some(&Value::Int(
            want_scaler["_growth_tracker"].as_i64().unwrap()
        ))
    );
    let group = &ck
        .root
        .get("opt")
        .unwrap()
        .get("param_groups")
        .unwrap()
        .as_seq()
        .unwrap()[0];
    // meta.json opt_param_group holds Python reprs: lr "0.001", betas "(0.9, 0.99)".
    let want_group = &meta["opt_param_group"];
    let lr: f64 = want_group["lr"].as_str().unwrap().parse().unwrap();
    assert_eq!(group.get("lr"), Some(&Value::Float(lr)));
    let betas: Vec<Value> = want_group["betas"]
        .as_str()
        .unwrap()
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(|b| Value::Float(b.trim().parse().unwrap()))
        .collect();
    assert_eq!(group.get("betas"), Some(&Value::Tuple(betas)));
    let n_params = meta["unet_params"].as_array().unwrap().len();
    assert_eq!(
        group.get("params").unwrap().as_seq().unwrap().len(),
        n_params
    );
    let state = ck.root.get("opt").unwrap().get("state").unwrap();
    assert_eq!(state.as_dict().unwrap().len(), n_params);
    let i = opt_index(&meta, "input_blocks.0.0.temporal_conv.weight");
    let s = state.get_int(i).unwrap();
    let adam_step = s.get("step").unwrap().as_tensor().unwrap();
    assert!(adam_step.shape.is_empty());
    assert_eq!(
        ck.read_f32(adam_step, &format!("opt.state.{i}.step"))
            .unwrap(),
        [step as f32]
    );
}

#[test]
fn state_dict_keys_shapes_and_storage_keys_match_meta_json() {
    let ck = open();
    let meta = meta();
    for (dict, meta_key) in [("model", "model_keys"), ("ema", "ema_keys")] {
        let sd = ck.state_dict(dict).unwrap();
        let expect = meta[meta_key].as_array().unwrap();
        assert_eq!(sd.len(), expect.len(), "{dict}");
        for ((name, t), e) in sd.iter().zip(expect) {
            // meta.json rows: [name, shape, dtype, storage key]
            assert_eq!(name, e[0].as_str().unwrap());
            let shape: Vec<u64> = e[1]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap())
                .collect();
            assert_eq!(t.shape, shape, "{name}");
            assert_eq!(t.storage.dtype.name(), e[2].as_str().unwrap(), "{name}");
            assert_eq!(t.storage.key, e[3].as_str().unwrap(), "{name}");
            assert!(
                t.is_contiguous() && t.offset == 0 && !t.requires_grad,
                "{name}"
            );
        }
    }
    // README: the 13 schedule buffers come first, then model.unet.* in unet_params order.
    let model = ck.state_dict("model").unwrap();
    let buffers = meta["schedule_buffers"].as_array().unwrap().len();
    let first = &meta["unet_params"][0];
    assert_eq!(
        model[buffers].0,
        format!("model.unet.{}", first[1].as_str().unwrap())
    );
    let first_shape: Vec<u64> = first[2]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap())
        .collect();
    assert_eq!(model[buffers].1.shape, first_shape);
    // ema.step is int64 [1] = [step]; ema.initted float32 [1] = meta.json ema_state.initted ([1.0]).
    let ema = ck.state_dict("ema").unwrap();
    let step = &ema.iter().find(|(n, _)| n == "step").unwrap().1;
    assert_eq!(step.storage.dtype, TorchDtype::I64);
    assert_eq!(ck.read_i64(step, "ema.step").unwrap(), [saved_step(&meta)]);
    assert!(
        ck.read_f32(step, "ema.step").is_err(),
        "int64 is not read as f32"
    );
    let initted = &ema.iter().find(|(n, _)| n == "initted").unwrap().1;
    let want_initted = meta["ema_state"]["initted"][0].as_f64().unwrap() as f32;
    assert_eq!(ck.read_f32(initted, "ema.initted").unwrap(), [want_initted]);
    // online_model.* shares the storages of model.* (same keys, same bytes).
    for (name, t) in &model {
        let online = &ema
            .iter()
            .find(|(n, _)| *n == format!("online_model.{name}"))
            .unwrap()
            .1;
        assert_eq!(online.storage, t.storage, "{name}");
    }
}

#[test]
fn schedule_buffers_are_bit_identical_to_golden_schedule() {
    let ck = open();
    let bytes = std::fs::read(common::golden("diffusion/schedule.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let model = ck.state_dict("model").unwrap();
    let ema = ck.state_dict("ema").unwrap();
    // README: the diffusion's registered buffers come first in the state dict, in the order meta.json
    // `schedule_buffers` lists them (the original registers 13: betas, alphas_cumprod, ..., loss_weight).
    let names: Vec<String> = meta()["schedule_buffers"]
        .as_array()
        .expect("meta.json schedule_buffers")
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    assert!(names.iter().any(|n| n == "betas"), "{names:?}");
    for (i, name) in names.iter().enumerate() {
        assert_eq!(
            model[i].0, *name,
            "schedule buffers come first, in this order"
        );
        let want: Vec<u32> = st_f32(&st, name).iter().map(|x| x.to_bits()).collect();
        let got: Vec<u32> = ck
            .read_f32(&model[i].1, name)
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect();
        assert_eq!(got, want, "model.{name}");
        let e = &ema
            .iter()
            .find(|(n, _)| *n == format!("ema_model.{name}"))
            .unwrap()
            .1;
        let got: Vec<u32> = ck
            .read_f32(e, name)
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect();
        assert_eq!(got, want, "ema_model.{name}");
    }
}

#[test]
fn parameters_match_reference_tensors() {
    let ck = open();
    let bytes = std::fs::read(common::golden("avdc-checkpoint/outputs.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let ema = ck.root.get("ema").unwrap();
    let model = ck.root.get("model").unwrap();
    let meta = meta();
    let mut n = 0;
    let mut expected = 0;
    for (ref_name, _) in st.tensors() {
        // README mapping rule: EMA weights = ema['ema_model.model.unet.' + name],
        // online = model['model.unet.' + name], Adam moments = opt.state[i] with i the index among model.unet.*.
        let (t, label) = if let Some(p) = ref_name.strip_prefix("ema_param.") {
            (ema.get(&format!("ema_model.model.unet.{p}")), p.to_string())
        } else if let Some(p) = ref_name.strip_prefix("online_param.") {
            (model.get(&format!("model.unet.{p}")), p.to_string())
        } else if let Some(p) = ref_name.strip_prefix("adam_exp_avg.") {
            (
                ck.root
                    .get("opt")
                    .unwrap()
                    .get("state")
                    .unwrap()
                    .get_int(opt_index(&meta, p))
                    .unwrap()
                    .get("exp_avg"),
                p.to_string(),
            )
        } else if let Some(p) = ref_name.strip_prefix("adam_exp_avg_sq.") {
            (
                ck.root
                    .get("opt")
                    .unwrap()
                    .get("state")
                    .unwrap()
                    .get_int(opt_index(&meta, p))
                    .unwrap()
                    .get("exp_avg_sq"),
                p.to_string(),
            )
        } else {
            continue;
        };
        expected += 1;
        let t = t
            .and_then(Value::as_tensor)
            .unwrap_or_else(|| panic!("no tensor for {ref_name}"));
        let got: Vec<u32> = ck
            .read_f32(t, &label)
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect();
        let want: Vec<u32> = st_f32(&st, &ref_name).iter().map(|x| x.to_bits()).collect();
        assert_eq!(got, want, "{ref_name}");
        n += 1;
    }
    // Every ema_param.* / online_param.* / adam_exp_avg*.* reference (6 + 6 + 2 in the shipped set).
    assert_eq!(n, expected);
    assert!(n > 0, "outputs.safetensors holds no reference tensors");
    // EMA differs from the online weights (README: max |EMA - online| = 0.01253).
    let a = ck
        .read_f32(
            ema.get("ema_model.model.unet.time_embed.0.weight")
                .unwrap()
                .as_tensor()
                .unwrap(),
            "e",
        )
        .unwrap();
    let b = ck
        .read_f32(
            model
                .get("model.unet.time_embed.0.weight")
                .unwrap()
                .as_tensor()
                .unwrap(),
            "o",
        )
        .unwrap();
    assert!(a.iter().zip(&b).any(|(x, y)| x != y));
}

#[test]
fn truncated_or_corrupt_checkpoints_are_typed_errors() {
    use avdc_pickle::torch::TorchError;
    let good = std::fs::read(common::golden("avdc-checkpoint/model-1.pt")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("model-9.pt");
    let ck = open();
    let root = ck.archive_root.clone();
    let pkl = ck.index.get(&format!("{root}/data.pkl")).unwrap().clone();
    let mut cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..10].to_vec(), "too short"),
        (good[..good.len() / 2].to_vec(), "end-of-central-directory"),
        (good[..good.len() - 10].to_vec(), "end-of-central-directory"),
    ];
    // The first local header's signature broken.
    let mut b = good.clone();
    b[0] = b'X';
    cases.push((b, "local header signature"));
    // data.pkl garbled: its first opcode (PROTO) becomes an unknown byte.
    let mut b = good.clone();
    b[pkl.data_offset as usize] = 0xff;
    cases.push((b, "unknown pickle opcode 0xff at byte 0"));
    // The zip member data/0 renamed in the central directory (its last occurrence in the file, since the
    // directory follows the payloads): the storage record is missing.
    let mut b = good.clone();
    let cd_name = format!("{root}/data/0");
    let cd_name = cd_name.as_bytes();
    let at = b
        .windows(cd_name.len() + 1)
        .rposition(|w| &w[..cd_name.len()] == cd_name && !w[cd_name.len()].is_ascii_digit())
        .expect("central directory entry of data/0");
    b[at + cd_name.len() - 1] = b'x';
    let no_member = format!("storage 0: no zip member {root}/data/0");
    cases.push((b, no_member.as_str()));
    for (bytes, expect) in cases {
        std::fs::write(&p, &bytes).unwrap();
        let e = TorchCheckpoint::open(&p).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("model-9.pt") && msg.contains(expect),
            "{expect}: {msg}"
        );
        assert!(!matches!(e, TorchError::Io { .. }), "{msg}");
    }
}
