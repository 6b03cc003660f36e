#![allow(clippy::field_reassign_with_default)]
//! Bad input gives a clear error (and, for commands, leaves the sim untouched — see
//! conformance.rs).
use corridor_sim::{action_to_ee_target, ActionLimits, ArmConfig, CommandError, MujocoPlant, Plant, Robot, Pose, SimError, BUNDLED_MJCF};

#[test]
fn missing_mjcf_path() {
    let err = MujocoPlant::from_path("/nonexistent/arm.xml", ArmConfig::default()).expect_err("must fail");
    assert!(matches!(err, SimError::ModelNotFound(ref p) if p.ends_with("arm.xml")), "{err}");
    assert!(err.to_string().contains("/nonexistent/arm.xml"));
}

#[test]
fn invalid_mjcf() {
    let err = MujocoPlant::from_xml_str("<mujoco><worldbody><body>", ArmConfig::default()).expect_err("must fail");
    assert!(matches!(err, SimError::ModelLoad { .. }), "{err}");
}

#[test]
fn model_without_named_joint() {
    let xml = BUNDLED_MJCF.replace("name=\"joint3\"", "name=\"elbow\"").replace("joint=\"joint3\"", "joint=\"elbow\"");
    let err = MujocoPlant::from_xml_str(&xml, ArmConfig::default()).expect_err("must fail");
    match err {
        SimError::MissingElement { kind, name } => {
            assert_eq!(kind, "joint");
            assert_eq!(name, "joint3");
        }
        e => panic!("unexpected {e}"),
    }
    // The same model loads with a config that names the joint.
    let mut cfg = ArmConfig::default();
    cfg.joints[2] = "elbow".into();
    assert!(MujocoPlant::from_xml_str(&xml, cfg).is_ok());
}

#[test]
fn model_without_named_site() {
    let xml = BUNDLED_MJCF.replace("name=\"ee_site\"", "name=\"tcp\"");
    let err = MujocoPlant::from_xml_str(&xml, ArmConfig::default()).expect_err("must fail");
    assert!(matches!(err, SimError::MissingElement { kind: "site", ref name } if name == "ee_site"), "{err}");
}

#[test]
fn config_errors() {
    let mut cfg = ArmConfig::default();
    cfg.joints.pop();
    assert!(matches!(MujocoPlant::bundled_with(cfg), Err(SimError::Config(_))));
    let mut cfg = ArmConfig::default();
    cfg.ee_site = "ee\0site".into();
    assert!(matches!(MujocoPlant::bundled_with(cfg), Err(SimError::Config(_))));
    let mut cfg = ArmConfig::default();
    cfg.actuators.swap(0, 1);
    assert!(matches!(MujocoPlant::bundled_with(cfg), Err(SimError::Config(_))));
    let mut cfg = ArmConfig::default();
    cfg.home[3] = 0.5;
    assert!(matches!(MujocoPlant::bundled_with(cfg), Err(SimError::Config(_))));
    assert!(matches!(ArmConfig::from_toml_str("ee_site = 3"), Err(SimError::Config(_))));
    let cfg = ArmConfig::from_toml_str("ee_site = \"ee_site\"\njoints = [\"joint1\",\"joint2\",\"joint3\",\"joint4\",\"joint5\",\"joint6\",\"joint7\"]").expect("parses");
    assert_eq!(cfg, ArmConfig::default());
}

#[test]
fn model_without_objects_rejects_object_tasks() {
    let cfg = ArmConfig { object_joint: None, bin_body: None, ..ArmConfig::default() };
    let mut p = MujocoPlant::bundled_with(cfg).expect("loads");
    assert!(p.reset(corridor_sim::Task::Reach, 0).is_ok());
    assert_eq!(p.reset(corridor_sim::Task::Push, 0).map(|_| ()), Err(corridor_sim::SceneError::MissingSceneElement("object joint")));
}

#[test]
fn nan_action() {
    let mut a = [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    assert!(action_to_ee_target(&Pose::identity(), &a, &ActionLimits::default()).is_ok());
    a[5] = f64::NAN;
    assert_eq!(
        action_to_ee_target(&Pose::identity(), &a, &ActionLimits::default()),
        Err(CommandError::NonFinite { what: "action", index: 5 })
    );
}

#[test]
fn action_semantics() {
    let reference = Pose::identity();
    let lim = ActionLimits::default();
    let t = action_to_ee_target(&reference, &[0.01, -0.02, 0.03, 0.0, 0.0, 0.1, -1.0], &lim).expect("ok");
    assert!((t.pose.pos - nalgebra::Vector3::new(0.01, -0.02, 0.03)).norm() < 1e-15);
    assert!((corridor_sim::pose::yaw_of(&t.pose.rot) - 0.1).abs() < 1e-12);
    assert_eq!(t.gripper, -1.0);
    // Clipping of magnitudes and gripper.
    let t = action_to_ee_target(&reference, &[1.0, 0.0, 0.0, 0.0, 0.0, 3.0, 7.0], &lim).expect("ok");
    assert!((t.pose.pos.norm() - lim.max_dpos).abs() < 1e-12);
    assert!((corridor_sim::pose::yaw_of(&t.pose.rot) - lim.max_drot).abs() < 1e-12);
    assert_eq!(t.gripper, 1.0);
}

#[test]
fn loads_by_path_with_toml_config() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
    let text = std::fs::read_to_string(dir.join("panda_arm.toml")).expect("example config");
    let cfg = ArmConfig::from_toml_str(&text).expect("parses");
    assert_eq!(cfg, ArmConfig::default());
    let p = MujocoPlant::from_path(dir.join("panda_scene.xml"), cfg).expect("loads");
    assert_eq!(p.timestep(), 0.001);
}
