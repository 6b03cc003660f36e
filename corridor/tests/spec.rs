//! `CorridorSpec`: the `[corridor]` table of a bundle manifest reads into it, with an error that
//! names the key for every defect, and `write_toml` writes what it reads back; the executor's
//! `[monitor]` table reads into `MonitorConfig` and back.
#![allow(clippy::unwrap_used)]

use corridor::{CorridorSpace, CorridorSpec, CorridorSpecError, SelectionMode, K_MAX};

const EXAMPLE: &str = "selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n";

fn parse(text: &str) -> Result<CorridorSpec, String> {
    toml::from_str::<CorridorSpec>(text).map_err(|e| e.to_string())
}

#[test]
fn the_example_table_reads() {
    let s = parse(EXAMPLE).unwrap();
    assert_eq!(s, CorridorSpec { selection: SelectionMode::Rdp { epsilon: 0.001 }, space: CorridorSpace::Increment, sigma: 1.0, k: 3 });
    assert_eq!(s.rdp_epsilon(), Some(0.001));
    let u = parse("selection = \"uniform\"\nspace = \"position\"\nsigma = 0.5\nk = 8\n").unwrap();
    assert_eq!(u, CorridorSpec { selection: SelectionMode::Uniform, space: CorridorSpace::Position, sigma: 0.5, k: 8 });
    assert_eq!(u.rdp_epsilon(), None);
    // as a section of a larger document, the way a manifest holds it
    #[derive(serde::Deserialize)]
    struct Doc {
        corridor: CorridorSpec,
    }
    let d: Doc = toml::from_str(&format!("[corridor]\n{EXAMPLE}")).unwrap();
    assert_eq!(d.corridor, s);
}

#[test]
fn write_toml_reads_back() {
    for spec in [
        parse(EXAMPLE).unwrap(),
        CorridorSpec { selection: SelectionMode::Uniform, space: CorridorSpace::Position, sigma: 2.0, k: 1 },
        CorridorSpec { selection: SelectionMode::Rdp { epsilon: 0.0 }, space: CorridorSpace::Increment, sigma: 0.1 + 0.2, k: K_MAX },
        CorridorSpec { selection: SelectionMode::Rdp { epsilon: 1e-12 }, space: CorridorSpace::Increment, sigma: 0.0, k: 2 },
    ] {
        let mut text = String::new();
        spec.write_toml(&mut text).unwrap();
        assert_eq!(parse(&text).unwrap(), spec, "{text}");
    }
    let mut text = String::new();
    parse(EXAMPLE).unwrap().write_toml(&mut text).unwrap();
    assert_eq!(text, EXAMPLE);
    // the keys it writes are the documented ones
    let keys: Vec<&str> = text.lines().filter_map(|l| l.split(" = ").next()).collect();
    assert_eq!(keys, CorridorSpec::KEYS);
}

#[test]
fn every_defect_names_its_key() {
    let cases: [(&str, &str); 12] = [
        ("selection = \"rpd\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n", "`selection` = \"rpd\" is not one of [\"rdp\", \"uniform\"]"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"cartesian\"\nsigma = 1.0\nk = 3\n", "`space` = \"cartesian\" is not one of [\"increment\", \"position\"]"),
        ("selection = \"rdp\"\nspace = \"increment\"\nsigma = 1.0\nk = 3\n", "`rdp_epsilon` (metres) is required"),
        ("selection = \"uniform\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n", "`rdp_epsilon` is only meaningful"),
        ("selection = \"rdp\"\nrdp_epsilon = -0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\n", "`rdp_epsilon` = -0.001 must be finite"),
        ("selection = \"rdp\"\nrdp_epsilon = nan\nspace = \"increment\"\nsigma = 1.0\nk = 3\n", "`rdp_epsilon` = NaN must be finite"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = -1.0\nk = 3\n", "`sigma` = -1 must be finite"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = inf\nk = 3\n", "`sigma` = inf must be finite"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 0\n", "`k` = 0 is not in 1..=8"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 9\n", "`k` = 9 is not in 1..=8"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nk = 3\n", "missing field `sigma`"),
        ("selection = \"rdp\"\nrdp_epsilon = 0.001\nspace = \"increment\"\nsigma = 1.0\nk = 3\nalpha = 2.0\n", "unknown field `alpha`"),
    ];
    for (text, want) in cases {
        let e = parse(text).unwrap_err();
        assert!(e.contains(want), "{text}: got {e:?}, want it to contain {want:?}");
    }
    assert!(parse("selection = 3\nspace = \"increment\"\nsigma = 1.0\nk = 3\n").unwrap_err().contains("selection"));
}

#[test]
fn from_keys_and_check() {
    assert_eq!(CorridorSpec::from_keys("rdp", Some(0.002), "position", 1.5, 4).map(|s| s.rdp_epsilon()), Ok(Some(0.002)));
    let e = |sel, eps, space, sigma, k| CorridorSpec::from_keys(sel, eps, space, sigma, k).unwrap_err();
    assert_eq!(e("RDP", Some(0.001), "increment", 1.0, 3), CorridorSpecError::UnknownSelection);
    assert_eq!(e("rdp", Some(0.001), "Increment", 1.0, 3), CorridorSpecError::UnknownSpace);
    assert_eq!(e("rdp", None, "increment", 1.0, 3), CorridorSpecError::MissingEpsilon);
    assert_eq!(e("uniform", Some(0.0), "increment", 1.0, 3), CorridorSpecError::UnusedEpsilon);
    assert_eq!(e("rdp", Some(f64::INFINITY), "increment", 1.0, 3).key(), "rdp_epsilon");
    assert_eq!(e("rdp", Some(0.001), "increment", f64::NAN, 3).key(), "sigma");
    assert_eq!(e("uniform", None, "increment", 1.0, K_MAX + 1), CorridorSpecError::BadK { k: K_MAX + 1 });
    assert_eq!(CorridorSpecError::UnknownSpace.key(), "space");
    // a spec built in code is checked the same way
    let mut s = CorridorSpec::from_keys("uniform", None, "increment", 1.0, 3).unwrap();
    assert_eq!(s.check(), Ok(()));
    s.sigma = -0.5;
    assert_eq!(s.check(), Err(CorridorSpecError::BadSigma { sigma: -0.5 }));
    for n in SelectionMode::NAMES {
        assert_eq!(SelectionMode::from_name(n, 0.01).unwrap().name(), n);
    }
    for (n, sp) in CorridorSpace::NAMES.iter().zip(CorridorSpace::ALL) {
        assert_eq!(CorridorSpace::from_name(n), Some(sp));
        assert_eq!(sp.name(), *n);
    }
}

#[test]
fn the_spec_serializes_to_the_table_write_toml_writes() {
    for text in [EXAMPLE, "selection = \"uniform\"\nspace = \"position\"\nsigma = 0.5\nk = 2\n"] {
        let s: CorridorSpec = toml::from_str(text).unwrap();
        let mut written = String::new();
        s.write_toml(&mut written).unwrap();
        assert_eq!(toml::to_string(&s).unwrap(), written);
        assert_eq!(toml::from_str::<CorridorSpec>(&written).unwrap(), s);
    }
}

#[test]
fn the_monitor_table_reads_back_what_it_writes_and_defaults_every_key() {
    use corridor::MonitorConfig;
    let d = MonitorConfig::default();
    assert_eq!(toml::from_str::<MonitorConfig>("").unwrap(), d, "every key optional");
    assert_eq!(d.selection, SelectionMode::Rdp { epsilon: corridor::DEFAULT_RDP_EPSILON });
    let u = MonitorConfig { selection: SelectionMode::Uniform, alpha: 3.5, plan_max: 0.01, ..d };
    for m in [d, u] {
        assert_eq!(toml::from_str::<MonitorConfig>(&toml::to_string(&m).unwrap()).unwrap(), m);
    }
    let t = toml::to_string(&u).unwrap();
    assert!(t.contains("selection = \"uniform\"") && t.contains("rdp_epsilon = "), "every key written: {t}");
    let m: MonitorConfig = toml::from_str("selection = \"rdp\"\nrdp_epsilon = 0.004\n").unwrap();
    assert_eq!(m.selection, SelectionMode::Rdp { epsilon: 0.004 });
    for (bad, needle) in [("alpah = 1.0\n", "unknown field `alpah`"), ("selection = \"zigzag\"\n", "unknown variant `zigzag`, expected `rdp` or `uniform`"), ("selection = \"uniform\"\nrdp_epsilon = -1.0\n", "`rdp_epsilon` = -1 must be finite")] {
        let e = toml::from_str::<MonitorConfig>(bad).expect_err(bad).to_string();
        assert!(e.contains(needle), "{bad}: {e}");
    }
}
