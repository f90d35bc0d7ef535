//! The three pickles of a Bridge raw trajectory (protocol 4, numpy 1.24), read from the bridge-sample fixture.

use crate::common;

use avdc_pickle::{ByteOrder, DtypeKind, Value, load_file};
use common::{CARROT, CARROT_DATED, bridge_traj};

#[test]
fn obs_dict_keys_dtypes_and_values() {
    let p = bridge_traj(CARROT, CARROT_DATED, 0).join("obs_dict.pkl");
    let v = load_file(&p).unwrap();
    let keys: Vec<&str> = v
        .as_dict()
        .unwrap()
        .iter()
        .map(|(k, _)| k.as_str().unwrap())
        .collect();
    // Writer order, from the fixture README's table.
    assert_eq!(
        keys,
        [
            "joint_effort",
            "qpos",
            "qvel",
            "full_state",
            "state",
            "desired_state",
            "time_stamp",
            "eef_transform",
            "high_bound",
            "low_bound",
            "env_done",
            "t_get_obs",
            "task_stage"
        ]
    );
    let fs = v.get("full_state").unwrap().as_ndarray().unwrap();
    // dtype('f8', False, True) + BUILD (3, '<', None, None, None, -1, -1, 0)
    assert_eq!(fs.shape, [10, 7]);
    assert_eq!(fs.dtype.name, "f8");
    assert_eq!(fs.dtype.kind, DtypeKind::Float);
    assert_eq!(fs.dtype.itemsize, 8);
    assert_eq!(fs.dtype.byte_order, ByteOrder::Little);
    assert!(!fs.fortran_order);
    let vals = fs.to_f64_vec().unwrap();
    // Python: struct.unpack('<70d', state[4])[:7] on the pickled BUILD tuple (numpy stubbed out).
    let row0 = [
        0.23804910480976105,
        -0.025926165282726288,
        0.12351208925247192,
        -0.07137858122587204,
        -0.23837576806545258,
        0.21139255166053772,
        0.9994885921478271,
    ];
    assert_eq!(&vals[..7], &row0);
    assert_eq!(vals[69], 0.8408563733100891);
    // The state values are f32 widened to f64 (README): the f32 conversion is exact.
    let f32s = fs.to_f32_vec().unwrap();
    assert!(vals.iter().zip(&f32s).all(|(a, b)| *a == f64::from(*b)));
    assert_eq!(
        v.get("state").unwrap(),
        v.get("full_state").unwrap(),
        "state = full_state for 3trans3rot"
    );
    assert_eq!(
        v.get("eef_transform").unwrap().as_ndarray().unwrap().shape,
        [10, 4, 4]
    );
    let ts = v.get("time_stamp").unwrap().as_seq().unwrap();
    assert_eq!(ts.len(), 10);
    assert_eq!(ts[0], Value::Float(1626909686.0089662));
    let done: Vec<bool> = v
        .get("env_done")
        .unwrap()
        .as_seq()
        .unwrap()
        .iter()
        .map(|b| b.as_bool().unwrap())
        .collect();
    assert_eq!(
        done,
        [
            false, false, false, false, false, false, false, false, false, true
        ]
    );
    let stage: Vec<i64> = v
        .get("task_stage")
        .unwrap()
        .as_seq()
        .unwrap()
        .iter()
        .map(|b| b.as_i64().unwrap())
        .collect();
    assert_eq!(stage, [0, 0, 0, 0, 0, 0, 0, 0, 0, 1]);
}

#[test]
fn policy_out_is_nine_teleop_dicts() {
    let p = bridge_traj(CARROT, CARROT_DATED, 0).join("policy_out.pkl");
    let v = load_file(&p).unwrap();
    let steps = v.as_seq().unwrap();
    assert_eq!(steps.len(), 9);
    for s in steps {
        assert_eq!(
            s.get("policy_type").unwrap().as_str(),
            Some("VRTeleopPolicy")
        );
        assert_eq!(s.get("actions").unwrap().as_ndarray().unwrap().shape, [7]);
        assert_eq!(
            s.get("new_robot_transform")
                .unwrap()
                .as_ndarray()
                .unwrap()
                .shape,
            [4, 4]
        );
    }
    // Python: struct.unpack('<7d', policy_out[8]['actions'] BUILD bytes)
    let last = steps[8]
        .get("actions")
        .unwrap()
        .as_ndarray()
        .unwrap()
        .to_f64_vec()
        .unwrap();
    assert_eq!(
        last,
        [
            0.0011300216428935528,
            4.032300421386026e-05,
            -0.004712732043117285,
            0.01096106693148613,
            0.024441521614789963,
            -0.017532264813780785,
            0.5601950287818909
        ]
    );
}

#[test]
fn agent_data_ros_messages_are_opaque_objects() {
    let p = bridge_traj(CARROT, CARROT_DATED, 0).join("agent_data.pkl");
    let v = load_file(&p).unwrap();
    assert_eq!(v.get("traj_ok"), Some(&Value::Bool(true)));
    assert_eq!(v.get("term_t").and_then(Value::as_i64), Some(9));
    assert_eq!(v.get("stats"), Some(&Value::None));
    let cams = v.get("camera_info").unwrap().as_seq().unwrap();
    assert_eq!(cams.len(), 3);
    for c in cams {
        // STACK_GLOBAL, EMPTY_TUPLE, NEWOBJ, <list of slot values>, BUILD (genpy __getstate__)
        let Value::Object {
            module,
            name,
            args,
            state,
            ..
        } = c
        else {
            panic!("not an object: {c:?}")
        };
        assert_eq!(
            (module.as_str(), name.as_str()),
            ("sensor_msgs.msg._CameraInfo", "CameraInfo")
        );
        assert_eq!(**args, Value::Tuple(vec![]));
        let slots = state.as_ref().unwrap().as_seq().unwrap();
        let Value::Object {
            module,
            name,
            state: hstate,
            ..
        } = &slots[0]
        else {
            panic!("header")
        };
        assert_eq!(
            (module.as_str(), name.as_str()),
            ("std_msgs.msg._Header", "Header")
        );
        let stamp = &hstate.as_ref().unwrap().as_seq().unwrap()[1];
        assert!(
            matches!(stamp, Value::Object { module, name, .. } if module == "genpy.rostime" && name == "Time")
        );
        assert_eq!(slots[1].as_i64(), Some(480));
        assert_eq!(slots[2].as_i64(), Some(640));
        assert_eq!(slots[3].as_str(), Some("plumb_bob"));
    }
    // Camera 0's K (Python: agent_data['camera_info'][0].state[5]).
    let k0 = &cams[0];
    let Value::Object { state, .. } = k0 else {
        unreachable!()
    };
    let k: Vec<f64> = state.as_ref().unwrap().as_seq().unwrap()[5]
        .as_seq()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(
        k,
        [
            616.3658, 0.0, 319.3052, 0.0, 616.1838, 244.4714, 0.0, 0.0, 1.0
        ]
    );
}
