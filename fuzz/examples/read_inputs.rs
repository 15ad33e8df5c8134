//! Runs the fuzzed readers on files and prints what each returns, in an ordinary build (no libFuzzer,
//! no sanitizer): for looking at a crash input from `artifacts/`. `.exr` files go to
//! `io::exr::read_gbuffer`, `.json` files to `model::parse_scene` and `model::parse_overlay`, anything
//! else to `io::gltf::load`. Usage: `cargo run --example read_inputs -- FILE...`.

use std::path::Path;

fn main() {
    for arg in std::env::args().skip(1) {
        let path = Path::new(&arg);
        let result = match path.extension().and_then(|e| e.to_str()) {
            Some("exr") => vkphong::io::exr::read_gbuffer(path).map(|g| {
                format!("a {}x{} G-buffer, {} background pixels", g.width, g.height, g.background_count())
            }),
            Some("json") => {
                std::fs::read_to_string(path).map_err(|e| vkphong::Error::io(path, e)).and_then(|text| {
                    let scene = vkphong::model::parse_scene(&text, &arg)
                        .map(|s| format!("a scene of {} lights", s.lights.len()));
                    let overlay = vkphong::model::parse_overlay(&text, &arg)
                        .map(|o| format!("an overlay of {} lights", o.lights.len()));
                    Ok(format!("{scene:?}; {overlay:?}"))
                })
            }
            _ => vkphong::io::gltf::load(path, &Default::default()).map(|s| {
                format!(
                    "{} vertices, {} triangles, {} lights",
                    s.mesh.vertices.len(),
                    s.mesh.indices.len() / 3,
                    s.lights.len()
                )
            }),
        };
        match result {
            Ok(what) => println!("{arg}: {what}"),
            Err(e) => println!("{arg}: error: {e}"),
        }
    }
}
