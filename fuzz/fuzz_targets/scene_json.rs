//! Scene JSON: `parse_scene` and `parse_overlay` on arbitrary bytes, then the overlay laid over the
//! scene. A scene that parses must survive `scene_to_json` and parse again to the same scene, up to the
//! last bit of a number: serde_json (without its `float_roundtrip` feature) may read the shortest
//! representation it writes back one unit in the last place off.
#![no_main]

use libfuzzer_sys::fuzz_target;
use serde_json::Value;
use vkphong::model::{parse_overlay, parse_scene, scene_to_json};

/// Equal values, numbers within a few units in the last place.
fn close(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => {
                x == y || (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs()) + 4.0 * f64::from_bits(1)
            }
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| close(x, y)),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w)))
        }
        _ => a == b,
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let scene = parse_scene(text, "fuzz.json");
    let overlay = parse_overlay(text, "fuzz.json");
    if let Ok(scene) = &scene {
        let written = scene_to_json(scene);
        let back = match parse_scene(&written.to_string(), "written.json") {
            Ok(back) => back,
            Err(e) => panic!("scene_to_json wrote a scene parse_scene refuses: {e}\n{written}"),
        };
        let again = scene_to_json(&back);
        assert!(close(&written, &again), "the scene read back differs:\n{written}\n{again}");
    }
    if let (Ok(mut scene), Ok(overlay)) = (scene, overlay) {
        let _ = overlay.apply(&mut scene, "fuzz.json");
    }
});
