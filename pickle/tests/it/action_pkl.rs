//! AVDC Meta-World `action.pkl` files through `load_action_lists`.

use crate::common;

use avdc_pickle::load_action_lists;

#[test]
fn avdc_sample_action_pkl_has_ten_lists() {
    let p = common::data("avdc-sample/metaworld/metaworld_dataset/assembly/corner/000/action.pkl");
    let lists = load_action_lists(&p).unwrap();
    // avdc-sample README: "a list of 10 lists of float64 arrays of shape (4,) with lengths
    // 132, 135, 137, 137, 143, 144, 149, 176, 266, 266; list 0 belongs to this video" (133 frames).
    let lens: Vec<usize> = lists.iter().map(Vec::len).collect();
    assert_eq!(lens, [132, 135, 137, 137, 143, 144, 149, 176, 266, 266]);
    assert!(lists.iter().flatten().all(|a| a.len() == 4));
    assert!(lists.iter().flatten().flatten().all(|x| x.is_finite()));
    // Not all zero: real actions.
    assert!(lists[0].iter().flatten().any(|&x| x != 0.0));
}

#[test]
fn metaworld_avdc_action_pkls_hold_one_full_episode() {
    let root = common::data("metaworld-avdc");
    let csv = std::fs::read_to_string(root.join("episodes.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (dir_c, frames_c) = (col("dir"), col("episode_frames"));
    let mut checked = 0;
    for line in lines.filter(|l| !l.is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        let p = root.join(f[dir_c]).join("action.pkl");
        let lists = load_action_lists(&p).unwrap();
        // README: "a list with one element: the episode's full, not subsampled, list of float64 (4,) actions
        // (episode_frames - 1 of them)".
        assert_eq!(lists.len(), 1, "{}", p.display());
        let episode_frames: usize = f[frames_c].parse().unwrap();
        assert_eq!(lists[0].len(), episode_frames - 1, "{}", p.display());
        assert!(lists[0].iter().all(|a| a.len() == 4));
        checked += 1;
    }
    // One action.pkl per video row of the fixture's episodes.csv.
    assert_eq!(
        checked,
        csv.lines().skip(1).filter(|l| !l.is_empty()).count()
    );
    assert!(checked > 0, "{}: no rows", root.display());
}

#[test]
fn non_list_pickle_is_a_layout_error_naming_the_file() {
    // obs_dict.pkl is a dict, not a list of lists.
    let p = common::bridge_traj(common::CARROT, common::CARROT_DATED, 0).join("obs_dict.pkl");
    let e = load_action_lists(&p).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("obs_dict.pkl") && msg.contains("not a list"),
        "{msg}"
    );
}
