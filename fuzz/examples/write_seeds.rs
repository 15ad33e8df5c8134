//! Writes the generated seeds of the fuzz corpus: EXR G-buffers (vkphong's own writer, then every
//! compression and block layout, f16/u32 channels, a Blender-style multilayer file), small glTF files
//! (.gltf with a data: URI, .glb with a BIN chunk, one using every feature the loader maps) and the limit
//! probes (headers that declare more than the limits allow). Run it from `fuzz/`:
//! `cargo run --example write_seeds` (the README's commands). The Blender assets and the scene JSON seeds
//! are plain files, copied by hand.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::*;
use serde_json::{json, Value};
use vkphong::GBuffer;

/// A 4 x 3 G-buffer: a tilted plane with three materials and two background pixels.
fn gbuffer() -> GBuffer {
    let (w, h) = (4u32, 3u32);
    let mut g = GBuffer::new(w, h).expect("a 4x3 G-buffer");
    for i in 0..g.len() {
        let (x, y) = ((i as u32 % w) as f32, (i as u32 / w) as f32);
        g.position[i] = [x - 1.5, y - 1.0, 0.25 * x];
        g.normal[i] = [-0.24, 0.0, 0.97];
        g.material[i] = (i % 3) as u32;
    }
    g.normal[5] = [0.0; 3]; // background
    g.position[10] = [f32::NAN, 0.0, 0.0]; // background
    g
}

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).expect("create the corpus folder");
    std::fs::write(dir.join(name), bytes).expect("write a seed");
    println!("{} ({} bytes)", dir.join(name).display(), bytes.len());
}

/// An EXR of `g` in vkphong's layout with the given encoding; normals as f16 and the material as u32
/// when `mixed`.
fn exr_bytes(g: &GBuffer, encoding: Encoding, mixed: bool, layer: Option<&str>) -> Vec<u8> {
    exr_bytes_with(g, encoding, mixed, layer, 0)
}

/// [`exr_bytes`] plus `extra` f16 channels `X00`, `X01`, ... (a G-buffer file may carry other passes).
fn exr_bytes_with(
    g: &GBuffer,
    encoding: Encoding,
    mixed: bool,
    layer: Option<&str>,
    extra: usize,
) -> Vec<u8> {
    let n = g.len();
    let f32s = |v: &[[f32; 3]], k: usize| FlatSamples::F32((0..n).map(|i| v[i][k]).collect());
    let f16s = |v: &[[f32; 3]], k: usize| FlatSamples::F16((0..n).map(|i| f16::from_f32(v[i][k])).collect());
    let (pos, nrm, mat) = match layer {
        Some(_) => {
            (["Position.X", "Position.Y", "Position.Z"], ["Normal.X", "Normal.Y", "Normal.Z"], "IndexMA.X")
        }
        None => (["P.X", "P.Y", "P.Z"], ["N.X", "N.Y", "N.Z"], "M"),
    };
    let mut list = Vec::new();
    for k in 0..3 {
        list.push(AnyChannel::new(pos[k], f32s(&g.position, k)));
        list.push(AnyChannel::new(nrm[k], if mixed { f16s(&g.normal, k) } else { f32s(&g.normal, k) }));
    }
    list.push(AnyChannel::new(
        mat,
        if mixed {
            FlatSamples::U32(g.material.clone())
        } else {
            FlatSamples::F32(g.material.iter().map(|&m| m as f32).collect())
        },
    ));
    for k in 0..extra {
        list.push(AnyChannel::new(format!("X{k:02}").as_str(), FlatSamples::F16(vec![f16::ZERO; n])));
    }
    let attributes = layer.map_or_else(LayerAttributes::default, LayerAttributes::named);
    let size = (g.width as usize, g.height as usize);
    let channels = AnyChannels::sort(SmallVec::from_vec(list));
    let image = Image::from_layer(Layer::new(size, attributes, encoding, channels));
    let mut out = Cursor::new(Vec::new());
    image.write().to_buffered(&mut out).expect("encode an EXR seed");
    out.into_inner()
}

/// Overwrites the `box2i` attribute `name` (`dataWindow`, `displayWindow`) in an EXR header.
fn patch_box(bytes: &mut [u8], name: &str, max: (i32, i32)) {
    let key = [name.as_bytes(), b"\0box2i\0", &16u32.to_le_bytes()].concat();
    let at = bytes.windows(key.len()).position(|w| w == key).expect("the attribute") + key.len();
    bytes[at..at + 16].copy_from_slice(&[0i32, 0, max.0, max.1].map(i32::to_le_bytes).concat());
}

fn exr_seeds(dir: &Path) {
    let g = gbuffer();
    let path = dir.join("gbuffer-4x3.exr");
    std::fs::create_dir_all(dir).expect("create the corpus folder");
    vkphong::io::exr::write_gbuffer(&path, &g).expect("write_gbuffer");
    println!("{}", path.display());

    use Compression::*;
    let tiles = |w, h| Blocks::Tiles(Vec2(w, h));
    for (name, compression, blocks, mixed) in [
        ("uncompressed-lines", Uncompressed, Blocks::ScanLines, false),
        ("rle-lines-f16-u32", RLE, Blocks::ScanLines, true),
        ("zip1-tiles", ZIP1, tiles(2, 2), false),
        ("zip16-lines-f16-u32", ZIP16, Blocks::ScanLines, true),
        ("piz-tiles-f16-u32", PIZ, tiles(4, 4), true),
        ("pxr24-lines", PXR24, Blocks::ScanLines, false),
        ("b44-lines-f16-u32", B44, Blocks::ScanLines, true),
        ("b44a-tiles-f16-u32", B44A, tiles(2, 3), true),
        ("dwaa-lines-f16-u32", DWAA(None), Blocks::ScanLines, true),
        ("dwab-tiles", DWAB(Some(45.0)), tiles(4, 4), false),
    ] {
        let encoding = Encoding { compression, blocks, line_order: LineOrder::Increasing };
        write(dir, &format!("gbuffer-4x3-{name}.exr"), &exr_bytes(&g, encoding, mixed, None));
    }
    // Blender's multilayer naming, `<layer>.Position.X` and so on.
    let blender = exr_bytes(&g, Encoding::SMALL_LOSSLESS, false, Some("ViewLayer"));
    write(dir, "gbuffer-4x3-blender-layer.exr", &blender);

    // Limit probes. A 100000 x 100000 data window: refused from the header (the pixel limit).
    let mut huge = exr_bytes(&g, Encoding::UNCOMPRESSED, false, None);
    patch_box(&mut huge, "dataWindow", (99_999, 99_999));
    patch_box(&mut huge, "displayWindow", (99_999, 99_999));
    write(dir, "limit-100000x100000.exr", &huge);
    // The largest square the pixel limit allows, in a file of a few hundred bytes: one tile as large as
    // the image, whose pixels the file cannot hold. Refused from the header and the file size, before
    // the decoder allocates its samples: 7 channels x 4 bytes a pixel, and 32 more f16 channels, which
    // the decoder also fills with zeros (4 GiB written).
    let side = (vkphong::gbuffer::MAX_PIXELS as f64).sqrt() as usize;
    let one = GBuffer::new(1, 1).expect("a 1x1 G-buffer");
    let tile = Encoding { compression: RLE, blocks: tiles(side, side), line_order: LineOrder::Increasing };
    let mut big = exr_bytes_with(&one, tile, false, None, 32);
    let max = side as i32 - 1;
    patch_box(&mut big, "dataWindow", (max, max));
    patch_box(&mut big, "displayWindow", (max, max));
    write(dir, "limit-max-pixels-tiny.exr", &big);
}

fn floats(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|f| f.to_le_bytes()).collect()
}

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            out.push(if k <= chunk.len() { A[(n >> (18 - 6 * k) & 63) as usize] as char } else { '=' });
        }
    }
    out
}

fn data_uri(bytes: &[u8]) -> String {
    format!("data:application/octet-stream;base64,{}", base64(bytes))
}

fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let pad = |v: &[u8], with: u8| {
        let mut v = v.to_vec();
        v.resize(v.len().div_ceil(4) * 4, with);
        v
    };
    let (json, bin) = (pad(json.to_string().as_bytes(), b' '), pad(bin, 0));
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend((12 + 8 + json.len() as u32 + 8 + bin.len() as u32).to_le_bytes());
    out.extend((json.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(bin);
    out
}

/// The unit square: 4 positions, then 6 u16 indices.
fn square_bytes() -> Vec<u8> {
    let mut b = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
    b.extend([0u16, 1, 2, 1, 3, 2].iter().flat_map(|i| i.to_le_bytes()));
    b
}

fn square_doc(buffer: Value) -> Value {
    json!({
        "asset": { "version": "2.0" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0 }],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "indices": 1 }] }],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3" },
            { "bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR" },
        ],
        "bufferViews": [
            { "buffer": 0, "byteLength": 48 },
            { "buffer": 0, "byteOffset": 48, "byteLength": 12 },
        ],
        "buffers": [buffer],
    })
}

/// Every feature the loader maps: a hierarchy (matrix and TRS, a mirror), strips and fans, u8 and u32
/// indices, normalised i16 positions, file normals, a sparse accessor, materials with
/// KHR_materials_specular, the three KHR_lights_punctual kinds and both camera projections.
fn full_doc() -> Value {
    let mut b = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]); // 0: 48 bytes
    b.extend(floats(&[0.0, 0.0, 1.0].repeat(4))); // 48: normals, 48 bytes
    b.extend([0u8, 1, 2, 3]); // 96: u8 strip indices
    b.extend([0u32, 1, 3, 2].iter().flat_map(|i| i.to_le_bytes())); // 100: u32 fan indices
    b.extend([0i16, 0, 0, 32767, 0, 0, 0, 32767, 0].iter().flat_map(|i| i.to_le_bytes())); // 116: 18
    b.extend([0, 0]); // 134: padding
    b.extend(2u16.to_le_bytes()); // 136: sparse index
    b.extend([0, 0]); // 138: padding
    b.extend(floats(&[0.5, 0.5, 0.5])); // 140: sparse value
    let len = b.len(); // 152
    json!({
        "asset": { "version": "2.0", "generator": "vkphong fuzz seeds" },
        "extensionsUsed": ["KHR_lights_punctual", "KHR_materials_specular"],
        "extensions": { "KHR_lights_punctual": { "lights": [
            { "type": "point", "color": [1.0, 0.9, 0.8], "intensity": 800.0 },
            { "type": "spot", "intensity": 500.0, "spot": { "innerConeAngle": 0.2, "outerConeAngle": 0.6 } },
            { "type": "directional", "color": [0.5, 0.5, 1.0], "intensity": 3.0 },
        ] } },
        "scene": 0,
        "scenes": [{ "nodes": [0, 4, 5] }],
        "nodes": [
            { "name": "root", "children": [1, 2, 3], "translation": [0.0, 0.0, -1.0] },
            { "mesh": 0, "rotation": [0.0, 0.0, 0.3826834, 0.9238795], "scale": [2.0, 2.0, 2.0] },
            { "mesh": 1, "matrix": [-1,0,0,0, 0,1,0,0, 0,0,1,0, 3,0,0,1] },
            { "name": "lamp", "translation": [0.0, 0.0, 5.0],
              "extensions": { "KHR_lights_punctual": { "light": 0 } } },
            { "name": "spot", "translation": [1.0, 1.0, 4.0],
              "extensions": { "KHR_lights_punctual": { "light": 1 } }, "children": [6] },
            { "name": "sun", "rotation": [0.7071068, 0.0, 0.0, 0.7071068],
              "extensions": { "KHR_lights_punctual": { "light": 2 } } },
            { "name": "eye", "camera": 0, "translation": [0.0, -3.0, 2.0] },
        ],
        "cameras": [
            { "type": "perspective", "perspective": { "yfov": 0.8, "aspectRatio": 1.5, "znear": 0.1, "zfar": 100.0 } },
            { "type": "orthographic", "orthographic": { "xmag": 2.0, "ymag": 1.0, "znear": 0.5, "zfar": 50.0 } },
        ],
        "materials": [
            { "name": "red plastic", "pbrMetallicRoughness": { "baseColorFactor": [0.8, 0.1, 0.1, 1.0],
              "metallicFactor": 0.0, "roughnessFactor": 0.3 },
              "extensions": { "KHR_materials_specular": { "specularFactor": 0.7, "specularColorFactor": [1.0, 0.9, 0.9] } } },
            { "name": "gold", "pbrMetallicRoughness": { "baseColorFactor": [1.0, 0.8, 0.3, 1.0],
              "metallicFactor": 1.0, "roughnessFactor": 0.5 } },
        ],
        "meshes": [
            { "name": "strips", "primitives": [
                { "attributes": { "POSITION": 0, "NORMAL": 1 }, "indices": 2, "mode": 5, "material": 0 },
                { "attributes": { "POSITION": 5 }, "mode": 4, "material": 1 },
            ] },
            { "name": "fan", "primitives": [
                { "attributes": { "POSITION": 0 }, "indices": 3, "mode": 6 },
                { "attributes": { "POSITION": 4 } },
            ] },
        ],
        "accessors": [
            { "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
              "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0] },
            { "bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3" },
            { "bufferView": 2, "componentType": 5121, "count": 4, "type": "SCALAR" },
            { "bufferView": 3, "componentType": 5125, "count": 4, "type": "SCALAR" },
            { "bufferView": 4, "componentType": 5122, "normalized": true, "count": 3, "type": "VEC3" },
            { "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
              "sparse": { "count": 1, "indices": { "bufferView": 5, "componentType": 5123 },
                          "values": { "bufferView": 6 } } },
        ],
        "bufferViews": [
            { "buffer": 0, "byteOffset": 0, "byteLength": 48, "byteStride": 12 },
            { "buffer": 0, "byteOffset": 48, "byteLength": 48 },
            { "buffer": 0, "byteOffset": 96, "byteLength": 4 },
            { "buffer": 0, "byteOffset": 100, "byteLength": 16 },
            { "buffer": 0, "byteOffset": 116, "byteLength": 18 },
            { "buffer": 0, "byteOffset": 136, "byteLength": 2 },
            { "buffer": 0, "byteOffset": 140, "byteLength": 12 },
        ],
        "buffers": [{ "byteLength": len, "uri": data_uri(&b) }],
    })
}

fn gltf_seeds(dir: &Path) {
    let bytes = square_bytes();
    let doc = square_doc(json!({ "byteLength": bytes.len(), "uri": data_uri(&bytes) }));
    write(dir, "square-indexed.gltf", serde_json::to_string_pretty(&doc).expect("JSON").as_bytes());
    let doc = square_doc(json!({ "byteLength": bytes.len() }));
    write(dir, "square-indexed.glb", &glb(&doc, &bytes));
    let full = full_doc();
    write(dir, "features.gltf", full.to_string().as_bytes());
    let options = vkphong::io::gltf::ImportOptions::default();
    let loaded = vkphong::io::gltf::load(&dir.join("features.gltf"), &options).expect("features.gltf loads");
    assert_eq!((loaded.lights.len(), loaded.cameras.len(), loaded.materials.len()), (3, 1, 3));

    // Limit probe: an accessor of 2^24 + 1 vertices over the 48-byte view is refused from the document
    // (the vertex limit), before any accessor is read.
    let mut huge = square_doc(json!({ "byteLength": bytes.len(), "uri": data_uri(&bytes) }));
    huge["accessors"][0]["count"] = json!((1u64 << 24) + 1);
    write(dir, "limit-vertices.gltf", huge.to_string().as_bytes());
}

fn main() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    exr_seeds(&corpus.join("exr_gbuffer"));
    gltf_seeds(&corpus.join("gltf"));
    // Every generated seed is read the way the fuzz targets read it (a panic here is a finding).
    for entry in std::fs::read_dir(corpus.join("exr_gbuffer")).expect("the EXR corpus") {
        let path = entry.expect("a seed").path();
        let result = vkphong::io::exr::read_gbuffer(&path);
        println!(
            "{}: {}",
            path.display(),
            result.map_or_else(|e| e.to_string(), |g| format!("{}x{}", g.width, g.height))
        );
    }
}
