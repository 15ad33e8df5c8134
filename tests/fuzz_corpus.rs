//! Replays the committed fuzz corpus (`fuzz/corpus/<target>/`: the seeds and what the 10-minute fuzz runs
//! found, minimised) through the same readers and checks as the cargo-fuzz targets in `fuzz/`, in an
//! ordinary test build. Every input must give either a value that passes the target's consistency
//! check or an error whose message names the file; none may panic. This keeps the fuzzers' findings
//! (the crashes they found, now fixed, are in the corpus as `regression-*` files) checked in CI, where
//! no fuzzer runs.

use std::path::{Path, PathBuf};

use vkphong::io::exr::read_gbuffer;
use vkphong::io::gltf::{load, ImportOptions};
use vkphong::model::{parse_overlay, parse_scene, scene_to_json};

#[path = "../fuzz/src/checks.rs"]
mod checks;

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files.len() > 10, "{}: only {} inputs", dir.display(), files.len());
    files
}

/// Runs `check` on every input of `target`, catching panics, and fails naming every input that panicked.
fn replay(target: &str, check: impl Fn(&Path) + std::panic::RefUnwindSafe) {
    let files = corpus(target);
    let panicked: Vec<String> = files
        .iter()
        .filter(|f| std::panic::catch_unwind(|| check(f)).is_err())
        .map(|f| f.display().to_string())
        .collect();
    assert!(
        panicked.is_empty(),
        "{} of {} {target} inputs panicked: {panicked:#?}",
        panicked.len(),
        files.len()
    );
    println!("{target}: {} inputs replayed", files.len());
}

/// An error must name the file it came from.
fn names_file(e: &vkphong::Error, path: &Path) {
    let text = e.to_string();
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(text.contains(&*name), "the error does not name {name}: {text}");
}

#[test]
fn scene_json_corpus() {
    replay("scene_json", |path| {
        let Ok(text) = std::fs::read_to_string(path) else { return };
        let name = path.display().to_string();
        match parse_scene(&text, &name) {
            Ok(scene) => {
                let written = scene_to_json(&scene).to_string();
                let back = parse_scene(&written, "written.json")
                    .unwrap_or_else(|e| panic!("scene_to_json wrote a scene parse_scene refuses: {e}"));
                assert_eq!(back.lights.len(), scene.lights.len());
                assert_eq!(back.materials.len(), scene.materials.len());
                if let Ok(overlay) = parse_overlay(&text, &name) {
                    let mut scene = scene;
                    let _ = overlay.apply(&mut scene, &name);
                }
            }
            Err(e) => names_file(&e, path),
        }
    });
}

#[test]
fn exr_gbuffer_corpus() {
    replay("exr_gbuffer", |path| match read_gbuffer(path) {
        Ok(g) => checks::check_exr_gbuffer(path, &g),
        Err(e) => names_file(&e, path),
    });
}

#[test]
fn gltf_corpus() {
    replay("gltf", |path| match load(path, &ImportOptions::default()) {
        Ok(s) => checks::check_gltf_scene(&s),
        Err(e) => names_file(&e, path),
    });
}
