//! Scene JSON: `parse_scene` and `parse_overlay` on arbitrary bytes, then the overlay laid over the
//! scene. A scene that parses must survive `scene_to_json` and parse again to the same scene.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vkphong::model::{parse_overlay, parse_scene, scene_to_json};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let scene = parse_scene(text, "fuzz.json");
    let overlay = parse_overlay(text, "fuzz.json");
    if let Ok(scene) = &scene {
        let written = scene_to_json(scene).to_string();
        let back = match parse_scene(&written, "written.json") {
            Ok(back) => back,
            Err(e) => panic!("scene_to_json wrote a scene parse_scene refuses: {e}\n{written}"),
        };
        // The file holds the lights resolved into world space, and no camera.
        let expected = vkphong::Scene { view_to_world: None, ..scene.resolved() };
        assert_eq!(back, expected, "the written scene differs from the resolved one");
    }
    if let (Ok(mut scene), Ok(overlay)) = (scene, overlay) {
        let _ = overlay.apply(&mut scene, "fuzz.json");
    }
});
