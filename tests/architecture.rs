//! The crate dependency rules of `ARCHITECTURE.md`, checked on the workspace's manifests
//! (`cargo metadata`, the dependency lists cargo itself builds from) and on the sources.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// `cargo metadata` of the workspace (its own packages only).
fn metadata() -> serde_json::Value {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let out = Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--no-deps",
            "--offline",
            "--format-version",
            "1",
        ])
        .arg("--manifest-path")
        .arg(&manifest)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("metadata is JSON")
}

/// Normal (not dev or build) dependencies of every workspace package, by package name.
fn normal_dependencies() -> BTreeMap<String, Vec<String>> {
    let meta = metadata();
    let mut deps = BTreeMap::new();
    for pkg in meta["packages"].as_array().expect("packages") {
        let names = pkg["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter(|d| d["kind"].is_null())
            .map(|d| d["name"].as_str().expect("name").to_string())
            .collect();
        deps.insert(pkg["name"].as_str().expect("name").to_string(), names);
    }
    deps
}

#[test]
fn crate_dependency_rules_hold() {
    let deps = normal_dependencies();
    for krate in ["cwyc-core", "cwyc-env", "cwyc-cli", "cwyc-py"] {
        assert!(deps.contains_key(krate), "{krate} is not in the workspace");
    }
    let forbidden: [(&str, &[&str]); 4] = [
        // The agent: no physics, no front end, no other crate of ours.
        (
            "cwyc-core",
            &[
                "cwyc-env",
                "cwyc-cli",
                "cwyc-py",
                "rapier2d",
                "clap",
                "indicatif",
                "ctrlc",
                "pyo3",
                "numpy",
                "anyhow",
                "candle-nn",
            ],
        ),
        // The arena: physics on core's types, no networks and no front end.
        (
            "cwyc-env",
            &[
                "cwyc-cli",
                "cwyc-py",
                "clap",
                "indicatif",
                "ctrlc",
                "pyo3",
                "numpy",
                "candle-core",
                "candle-nn",
            ],
        ),
        // The program knows nothing of Python.
        ("cwyc-cli", &["cwyc-py", "pyo3", "numpy"]),
        // The wheel links the libraries, not the program, and draws no terminal progress.
        ("cwyc-py", &["cwyc-cli", "clap", "indicatif", "ctrlc"]),
    ];
    let mut broken = Vec::new();
    for (krate, bad) in forbidden {
        for d in &deps[krate] {
            if bad.contains(&d.as_str()) {
                broken.push(format!("{krate} depends on {d}"));
            }
        }
    }
    assert!(broken.is_empty(), "dependency rules broken: {broken:?}");
}

#[test]
fn the_program_is_a_binary_only() {
    let meta = metadata();
    let cli = meta["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .find(|p| p["name"] == "cwyc-cli")
        .expect("cwyc-cli is in the workspace");
    let kinds: Vec<String> = cli["targets"]
        .as_array()
        .expect("targets")
        .iter()
        .filter(|t| t["kind"] != serde_json::json!(["test"]))
        .map(|t| format!("{} {}", t["kind"], t["name"].as_str().unwrap_or_default()))
        .collect();
    assert_eq!(kinds, [r#"["bin"] cwyc"#], "cwyc-cli has a library again");
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("readable source folder") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn core_names_no_physics_engine_and_no_front_end() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/cwyc-core/src");
    let mut files = Vec::new();
    sources(&root, &mut files);
    assert!(
        files.len() > 20,
        "found only {} files under {root:?}",
        files.len()
    );
    let mut hits = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).expect("readable source");
        for needle in [
            "rapier2d::",
            "cwyc_env::",
            "clap::",
            "indicatif::",
            "pyo3::",
        ] {
            if text.contains(needle) {
                hits.push(format!("{} uses {needle}", f.display()));
            }
        }
    }
    assert!(hits.is_empty(), "{hits:?}");
}

/// The arena's physics, rendering and scripted control do not use the experiment driver:
/// only `world.rs` (the arena as the driver's world) and `analysis/` do.
#[test]
fn the_arena_does_not_use_the_experiments() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/cwyc-env/src");
    let mut hits = Vec::new();
    let mut seen = Vec::new();
    for entry in std::fs::read_dir(&root).expect("readable source folder") {
        let path = entry.expect("entry").path();
        if path.is_dir()
            || path
                .file_name()
                .is_some_and(|n| n == "lib.rs" || n == "world.rs")
        {
            continue;
        }
        seen.push(
            path.file_name()
                .expect("a name")
                .to_string_lossy()
                .into_owned(),
        );
        let text = std::fs::read_to_string(&path).expect("readable source");
        for needle in ["crate::experiment", "experiment::"] {
            if text.contains(needle) {
                hits.push(format!("{} uses {needle}", path.display()));
            }
        }
    }
    seen.sort();
    for physics in [
        "arena.rs",
        "config.rs",
        "render.rs",
        "scene.rs",
        "scripted.rs",
    ] {
        assert!(
            seen.iter().any(|s| s == physics),
            "{physics} not found in {seen:?}"
        );
    }
    assert!(hits.is_empty(), "{hits:?}");
}
