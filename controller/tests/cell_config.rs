//! `cell.toml`: the example in deploy/ is valid; bad fields are refused by name.

use controller::cell_config::CellConfig;

const EXAMPLE: &str = include_str!("../../deploy/cell.toml");

#[test]
fn the_example_config_is_valid() {
    let c = CellConfig::from_toml_str(EXAMPLE, "cell.toml").unwrap();
    assert_eq!(c.robot.rtde_port, 30004);
    assert_eq!(c.controller.buffer, 2);
}

/// `s` without its lines that set one of `keys`.
fn without_settings(s: &str, keys: &[&str]) -> String {
    s.lines()
        .filter(|l| !keys.iter().any(|k| l.starts_with(&format!("{k} ="))))
        .map(|l| format!("{l}\n"))
        .collect()
}

/// `s` without the settings that are the network alone's (`views`, `unpack_margin`), for a
/// config of another policy.
fn without_network_alone_settings(s: &str) -> String {
    without_settings(s, &["views", "unpack_margin"])
}

fn error_of(from: &str, to: &str) -> String {
    assert!(EXAMPLE.contains(from), "{from}");
    CellConfig::from_toml_str(&EXAMPLE.replacen(from, to, 1), "cell.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_fields_are_named() {
    assert!(error_of("speed = 0.5", "speed = nan").contains("`speed`"));
    assert!(error_of("grid_m = 0.05", "grid_m = -1.0").contains("`geometry.grid_m`"));
    assert!(error_of("host = \"192.168.1.10\"", "host = \"robot\"").contains("`robot.host`"));
    assert!(error_of("buffer = 2", "buffer = 9").contains("`buffer`"));
    assert!(error_of("watchdog_packets = 5", "watchdog_packets = 0").contains("`watchdog_packets`"));
    assert!(error_of("watchdog_packets = 5", "watchdog_packtes = 5").contains("watchdog_packtes"));
    assert!(error_of(
        "conveyor_serial = \"123622270002\"",
        "conveyor_serial = \"123622270001\""
    )
    .contains("`cameras.conveyor_serial`"));
}

/// The planner plays a heuristic or PUN; a model is for PUN only, and a path is taken from the
/// config file's directory.
#[test]
fn the_planner_policy_may_be_pun_with_a_model() {
    // The example runs the embedded int8 network.
    let c = CellConfig::from_toml_str(EXAMPLE, "cell.toml").unwrap();
    assert!(c.planner.quantized);
    assert_eq!(
        c.model_path(std::path::Path::new("/etc/cell/cell.toml")),
        None
    );
    let pun = EXAMPLE.replacen(
        "policy = \"pun\"",
        "policy = \"pun\"\nmodel = \"models/pun-data1-int8.onnx\"",
        1,
    );
    let c = CellConfig::from_toml_str(&pun, "cell.toml").unwrap();
    assert_eq!(c.planner.policy, "pun");
    assert!(c.planner.quantized);
    assert_eq!(
        c.model_path(std::path::Path::new("/etc/cell/cell.toml")),
        Some(std::path::PathBuf::from(
            "/etc/cell/models/pun-data1-int8.onnx"
        ))
    );
    assert!(error_of("policy = \"pun\"", "policy = \"pun-fancy\"").contains("`planner.policy`"));
    assert!(error_of(
        "policy = \"pun\"",
        "policy = \"first-fit\"\nmodel = \"m.onnx\""
    )
    .contains("`planner.model`"));
    // A swap margin for pun-search with swaps only, finite and ≥ 0.
    let search = without_network_alone_settings(EXAMPLE)
        .replacen(
            "policy = \"pun\"",
            "policy = \"pun-search\"\nswap_margin = 0.8",
            1,
        )
        .replacen("quantized = true", "", 1);
    let c = CellConfig::from_toml_str(&search, "cell.toml").unwrap();
    assert_eq!(c.planner.swap_margin, Some(0.8));
    for bad in ["-0.1", "nan", "inf"] {
        let s = search.replacen("swap_margin = 0.8", &format!("swap_margin = {bad}"), 1);
        let e = CellConfig::from_toml_str(&s, "cell.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`planner.swap_margin`"), "{bad}: {e}");
    }
    let s = search.replacen("swap_margin = 0.8", "swap_margin = 0.8\nswaps = false", 1);
    let e = CellConfig::from_toml_str(&s, "cell.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("`planner.swap_margin`"), "{e}");
    // An unpack cost for pun-search only, finite and ≥ 0.
    let s = search.replacen("swap_margin = 0.8", "unpack_cost = 0.04", 1);
    let c = CellConfig::from_toml_str(&s, "cell.toml").unwrap();
    assert_eq!(c.planner.unpack_cost, Some(0.04));
    for bad in ["-0.1", "nan", "inf"] {
        let s = search.replacen("swap_margin = 0.8", &format!("unpack_cost = {bad}"), 1);
        let e = CellConfig::from_toml_str(&s, "cell.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`planner.unpack_cost`"), "{bad}: {e}");
    }
    assert!(
        error_of("policy = \"pun\"", "policy = \"pun\"\nunpack_cost = 0.1")
            .contains("`planner.unpack_cost`")
    );
    // Views of the network for a PUN policy (the example takes 4), a count the bin has.
    let c = CellConfig::from_toml_str(EXAMPLE, "cell.toml").unwrap();
    assert_eq!(c.planner.views, Some(4));
    for bad in ["views = 3", "views = 0"] {
        let s = EXAMPLE.replacen("views = 4", bad, 1);
        let e = CellConfig::from_toml_str(&s, "cell.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`planner.views`"), "{bad}: {e}");
    }
    let e = CellConfig::from_toml_str(&EXAMPLE.replacen("views = 4", "views = -1", 1), "cell.toml")
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("views"), "{e}");
    // Views are the network alone's: pun-search refuses them.
    let e = CellConfig::from_toml_str(&format!("{search}\n"), "cell.toml").map(|_| ());
    assert!(e.is_ok());
    let with_views = search.replacen(
        "policy = \"pun-search\"",
        "policy = \"pun-search\"\nviews = 2",
        1,
    );
    let e = CellConfig::from_toml_str(&with_views, "cell.toml")
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`planner.views`"), "{e}");
    let heuristic = EXAMPLE
        .replacen("policy = \"pun\"", "policy = \"floor\"", 1)
        .replacen("\nquantized = true\n", "\n", 1);
    let e = CellConfig::from_toml_str(&heuristic, "cell.toml")
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`planner.views`"), "{e}");
    // An unpack margin for the network alone with its unpack branch, finite and ≥ 0.
    let bare = without_settings(EXAMPLE, &["unpack_margin"]);
    let with_margin = |v: &str| {
        bare.replacen(
            "\nviews = 4\n",
            &format!("\nviews = 4\nunpack_margin = {v}\n"),
            1,
        )
    };
    let c = CellConfig::from_toml_str(&with_margin("0.01"), "cell.toml").unwrap();
    assert_eq!(c.planner.unpack_margin, Some(0.01));
    assert_eq!(
        CellConfig::from_toml_str(&bare, "cell.toml")
            .unwrap()
            .planner
            .unpack_margin,
        None
    );
    for bad in ["-0.01", "nan", "inf"] {
        let e = CellConfig::from_toml_str(&with_margin(bad), "cell.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`planner.unpack_margin`"), "{bad}: {e}");
    }
    for other in ["pun-pack-only", "pun-random-unpack"] {
        let s =
            with_margin("0.01").replacen("policy = \"pun\"", &format!("policy = \"{other}\""), 1);
        let e = CellConfig::from_toml_str(&s, "cell.toml")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`planner.unpack_margin`"), "{other}: {e}");
    }
    let e = CellConfig::from_toml_str(
        &search.replacen("swap_margin = 0.8", "unpack_margin = 0.01", 1),
        "cell.toml",
    )
    .map(|_| ())
    .unwrap_err()
    .to_string();
    assert!(e.contains("`planner.unpack_margin`"), "{e}");
    // `quantized` names PUN's int8 model: with a heuristic it is a mistake, said so.
    assert!(error_of("policy = \"pun\"", "policy = \"floor\"").contains("`planner.model`"));
}

#[test]
fn a_missing_calibration_is_refused() {
    let dir = std::env::temp_dir().join(format!("cell-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cell.toml");
    std::fs::write(
        &path,
        EXAMPLE.replace("/etc/cell/calibration.toml", "nope.toml"),
    )
    .unwrap();
    let e = CellConfig::load(&path).unwrap_err().to_string();
    assert!(e.contains("calibration") && e.contains("nope.toml"), "{e}");
}

/// `pun-search` swaps by default; `swaps = false` turns them off, and a value that is not a
/// boolean is refused.
#[test]
fn swaps_are_on_unless_the_config_says_no() {
    let c = CellConfig::from_toml_str(EXAMPLE, "cell.toml").unwrap();
    assert!(c.planner.swaps);
    let off = without_network_alone_settings(EXAMPLE).replacen(
        "policy = \"pun\"",
        "policy = \"pun-search\"\nswaps = false",
        1,
    );
    let c = CellConfig::from_toml_str(&off, "cell.toml").unwrap();
    assert!(!c.planner.swaps);
    assert!(CellConfig::from_toml_str(
        &EXAMPLE.replacen("policy = \"pun\"", "policy = \"pun\"\nswaps = 3", 1),
        "cell.toml"
    )
    .is_err());
}

#[test]
fn a_config_at_another_period_keeps_its_durations() {
    use controller::config::ControllerConfig;
    let c = ControllerConfig::sim_default(
        planner::geometry::BinDims {
            l: 10,
            w: 10,
            h: 10,
        },
        2,
    );
    assert_eq!(c.period_s, 0.002);
    let cb3 = c.at_period(0.008);
    assert_eq!(cb3.period_s, 0.008);
    // 2500 ticks of 2 ms are 625 of 8 ms; 10 ticks (20 ms) round up to 3 (24 ms), never down.
    assert_eq!(
        (
            cb3.move_timeout_ticks,
            cb3.planner_timeout_ticks,
            cb3.release_ticks
        ),
        (625, 625, 3)
    );
    assert_eq!(cb3.grip_timeout_ticks, 25);
    assert_eq!(cb3.camera_max_age_ticks, 13);
    assert_eq!(cb3.camera_timeout_ticks, 63);
    assert_eq!(cb3.conveyor_timeout_ticks, 1250);
    // Counts that are not durations stay as written.
    assert_eq!(cb3.watchdog_packets, c.watchdog_packets);
    assert_eq!(cb3.heartbeat_ticks, c.heartbeat_ticks);
    assert_eq!(cb3.geometry, c.geometry);
    assert!(cb3.validate().is_ok());
    // And back: at least the original durations.
    let back = cb3.at_period(0.002);
    assert_eq!(back.move_timeout_ticks, 2500);
    assert!(back.release_ticks >= c.release_ticks);
    // A one-tick setting stays at least one tick however fast the period.
    let mut one = c.clone();
    one.grip_timeout_ticks = 1;
    assert_eq!(one.at_period(0.0001).grip_timeout_ticks, 20);
    assert_eq!(one.at_period(1.0).grip_timeout_ticks, 1);
}

#[test]
fn realtime_settings_are_checked_by_name() {
    let c = CellConfig::from_toml_str(EXAMPLE, "cell.toml").unwrap();
    assert_eq!(c.realtime.priority, Some(80));
    assert!(c.realtime.lock_memory);
    let e = error_of("priority = 80", "priority = 0");
    assert!(
        e.contains("realtime.priority") && e.contains("1 to 99"),
        "{e}"
    );
    let e = error_of("priority = 80", "priority = 100");
    assert!(e.contains("realtime.priority"), "{e}");
    let e = error_of("lock_memory = true", "lock_memory = true\ncpu = 100000");
    assert!(e.contains("realtime.cpu"), "{e}");
    let e = error_of("lock_memory = true", "lock_memory = true\nniceness = 3");
    assert!(e.contains("niceness"), "{e}");
    // No section: nothing is changed.
    let start = EXAMPLE.find("[realtime]").unwrap();
    let end = start + EXAMPLE[start..].find("\n\n").unwrap();
    let without = format!("{}{}", &EXAMPLE[..start], &EXAMPLE[end..]);
    let c = CellConfig::from_toml_str(&without, "cell.toml").unwrap();
    assert!(c.realtime.is_empty());
}
