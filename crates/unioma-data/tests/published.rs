//! The HDF5 readers on files written here with the HDF5 library (the Vision&Touch reader is
//! also run on the vfd generator's output by the CLI tests).
#![cfg(feature = "hdf5")]

use ndarray::{Array1, Array2, Array3, Array4};
use unioma_data::published::{read_push, read_vision_touch};
use unioma_data::TargetData;

fn write_push_file(path: &std::path::Path, trajectories: usize, t: usize) {
    let f = hdf5::File::create(path).unwrap();
    for k in 0..trajectories {
        let g = f.create_group(&format!("traj{k}")).unwrap();
        let obj = Array2::from_shape_fn((t, 2), |(i, j)| (k * 100 + i * 2 + j) as f32);
        let eef = Array2::from_shape_fn((t, 3), |(i, j)| (i + j) as f32 * 0.1);
        let force = Array2::from_shape_fn((t, 6), |(i, j)| (i * 6 + j) as f32);
        let contact = Array1::from_shape_fn(t, |i| (i % 3 == 0) as u8 as f32);
        let image = Array3::from_shape_fn((t, 32, 32), |(i, y, x)| ((i + y + x) % 256) as u8);
        g.new_dataset_builder()
            .with_data(&obj)
            .create("Cylinder0_pos")
            .unwrap();
        g.new_dataset_builder()
            .with_data(&eef)
            .create("eef_pos")
            .unwrap();
        g.new_dataset_builder()
            .with_data(&force)
            .create("force")
            .unwrap();
        g.new_dataset_builder()
            .with_data(&contact)
            .create("contact")
            .unwrap();
        g.new_dataset_builder()
            .with_data(&image)
            .create("image")
            .unwrap();
    }
}

#[test]
fn push_trajectories_become_samples_with_next_step_targets() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("push.h5");
    write_push_file(&path, 5, 40);
    let (m, splits) = read_push(&path, 0).unwrap();
    assert_eq!(m.splits.values().sum::<usize>(), 5 * 39);
    let train = &splits["train"];
    assert_eq!(train.modalities["image"].shape()[1..], [1, 32, 32]);
    assert_eq!(train.modalities["force"].shape()[1..], [32, 6]);
    // Every sample's target is the object position one step later, and its force window ends
    // at its own step: check through the trajectory ids.
    let TargetData::Values(next) = &train.targets["object_next"] else {
        panic!()
    };
    let TargetData::Labels(traj) = &train.targets["trajectory"] else {
        panic!()
    };
    let force = &train.modalities["force"];
    for i in 0..train.n {
        let k = traj[i] as f32;
        // object x at step s + 1 is k*100 + 2(s+1); the window's last row is force[s] = 6s.
        let s_plus_1 = (next[[i, 0]] - 100.0 * k) / 2.0;
        assert_eq!(force[[i, 31, 0]], 6.0 * (s_plus_1 - 1.0));
    }
    assert!(
        splits.values().all(|s| s.n % 39 == 0),
        "splits follow trajectories"
    );
}

#[test]
fn vision_touch_chunks_are_joined_per_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    for traj in 0..3 {
        for k in 0..2 {
            let f = hdf5::File::create(dir.path().join(format!("run_{traj}_{k}_1000.h5"))).unwrap();
            let t = 50;
            let offset = (k * t) as f32;
            let put3 = |name: &str, a: Array3<f32>| {
                f.new_dataset_builder().with_data(&a).create(name).unwrap()
            };
            let put2 = |name: &str, a: Array2<f32>| {
                f.new_dataset_builder().with_data(&a).create(name).unwrap()
            };
            let image =
                Array4::from_shape_fn((t, 8, 8, 3), |(i, y, x, c)| ((i + y + x + c) % 200) as u8);
            f.new_dataset_builder()
                .with_data(&image)
                .create("image")
                .unwrap();
            f.new_dataset_builder()
                .with_data(&Array4::<f32>::from_elem((t, 8, 8, 1), 3.0))
                .create("depth_data")
                .unwrap();
            f.new_dataset_builder()
                .with_data(&Array4::<f32>::zeros((t, 8, 8, 2)))
                .create("optical_flow")
                .unwrap();
            put3(
                "ee_forces_continuous",
                Array3::from_shape_fn((t, 50, 6), |(i, _, _)| (offset + i as f32) * 0.01),
            );
            put2(
                "proprio",
                Array2::from_shape_fn((t, 8), |(i, j)| offset + i as f32 + j as f32 * 0.001),
            );
            put2(
                "action",
                Array2::from_shape_fn((t, 4), |(i, _)| offset + i as f32),
            );
            put2(
                "contact",
                Array2::from_shape_fn((t, 50), |(i, _)| ((offset as usize + i) % 2) as f32),
            );
        }
    }
    let (m, splits) = read_vision_touch(dir.path(), 2, 0).unwrap();
    assert_eq!(m.modalities.len(), 7);
    assert_eq!(m.splits.values().sum::<usize>(), 3 * 99);
    let s = &splits["train"];
    assert_eq!(s.modalities["image"].shape()[1..], [3, 4, 4]);
    assert!(
        s.modalities["depth"].iter().all(|&d| d == 2.0),
        "depth clipped to 2"
    );
    let TargetData::Values(yaw) = &s.targets["ee_yaw_next"] else {
        panic!()
    };
    let TargetData::Labels(contact) = &s.targets["contact_next"] else {
        panic!()
    };
    for i in 0..s.n {
        // proprio[t+1][0] = t + 1 across the chunk boundary; action is action[t+1].
        let t_next = yaw[[i, 0]];
        assert_eq!(s.modalities["action"][[i, 0]], t_next);
        assert_eq!(s.modalities["proprio"][[i, 0]], t_next - 1.0);
        assert_eq!(contact[i], (t_next as i64) % 2);
    }
    // A trajectory whose contact rows are another width is refused, naming the key.
    let odd = dir.path().join("odd_0_1000.h5");
    {
        let f = hdf5::File::create(&odd).unwrap();
        let t = 50;
        f.new_dataset_builder()
            .with_data(&Array4::<u8>::zeros((t, 8, 8, 3)))
            .create("image")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array4::<f32>::zeros((t, 8, 8, 1)))
            .create("depth_data")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array4::<f32>::zeros((t, 8, 8, 2)))
            .create("optical_flow")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array3::<f32>::zeros((t, 50, 6)))
            .create("ee_forces_continuous")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array2::<f32>::zeros((t, 8)))
            .create("proprio")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array2::<f32>::zeros((t, 4)))
            .create("action")
            .unwrap();
        f.new_dataset_builder()
            .with_data(&Array2::<f32>::zeros((t, 40)))
            .create("contact")
            .unwrap();
    }
    let e = read_vision_touch(dir.path(), 1, 0).unwrap_err().to_string();
    assert!(e.contains("contact"), "{e}");
    std::fs::remove_file(&odd).unwrap();
    let bad = dir.path().join("junk_0_1000.h5");
    std::fs::write(&bad, b"not hdf5").unwrap();
    let e = read_vision_touch(dir.path(), 1, 0).unwrap_err().to_string();
    assert!(e.contains("junk_0_1000.h5"), "{e}");
}
