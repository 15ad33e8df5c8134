//! OpenEXR G-buffers and images.
//!
//! A G-buffer file holds `P.X P.Y P.Z` (world position), `N.X N.Y N.Z` (normal) and optionally `M`
//! (material index as a float holding an integer; 0 when absent). Blender's multilayer pass names are
//! accepted too: `<layer>.Position.X/Y/Z`, `<layer>.Normal.X/Y/Z` and `<layer>.IndexMA.X`.

use std::collections::HashMap;
use std::io::Cursor;
use std::path::Path;

use ::exr::prelude::*;

use crate::error::{Error as VkError, Result};
use crate::gbuffer::{check_size, is_background, GBuffer};

/// Most channels a G-buffer file may declare (hostile files declare thousands).
pub const MAX_CHANNELS: usize = 256;

fn bad(path: &Path, field: &str, msg: impl Into<String>) -> VkError {
    VkError::input(path.display().to_string(), field, msg)
}

fn truncated(path: &Path, why: &dyn std::fmt::Display) -> VkError {
    bad(
        path,
        "file",
        format!("truncated or corrupt OpenEXR file: a chunk or table points past its end ({why})"),
    )
}

fn exr_error(path: &Path, e: ::exr::error::Error) -> VkError {
    match e {
        ::exr::error::Error::Io(io) if io.kind() == std::io::ErrorKind::NotFound => VkError::io(path, io),
        // A file cut short: read past its end, or (as the decoder reports it, also for an offset table
        // that is wrong) a chunk or table that points past its end.
        ::exr::error::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => truncated(path, &io),
        ::exr::error::Error::Invalid(m) if m.contains("missing bytes") => truncated(path, &m),
        ::exr::error::Error::NotSupported(m) => {
            bad(path, "file", format!("an OpenEXR feature vkphong does not read: {m}"))
        }
        other => bad(path, "file", format!("not a valid OpenEXR file: {other}")),
    }
}

/// One channel's samples as f32, with its sample count.
fn samples_f32(s: &FlatSamples) -> Vec<f32> {
    match s {
        FlatSamples::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::U32(v) => v.iter().map(|&u| u as f32).collect(),
    }
}

/// Every set of channel names a vector pass may have in this file, each with the Blender layer it
/// belongs to ("" for plain names): the plain `P.X/Y/Z`, then `<layer>.Position.X/Y/Z` for every layer
/// that has one of them, then the bare `Position.X/Y/Z` a single-layer Blender file may use.
fn vector_sets(names: &[String], short: &str, blender: &str) -> Vec<(String, [String; 3])> {
    let axes = |prefix: &str| ["X", "Y", "Z"].map(|a| format!("{prefix}.{a}"));
    let mut layers: Vec<&str> = names
        .iter()
        .filter_map(|n| ["X", "Y", "Z"].iter().find_map(|a| n.strip_suffix(&format!(".{blender}.{a}"))))
        .collect();
    layers.sort_unstable();
    layers.dedup();
    let mut sets = vec![(String::new(), axes(short))];
    sets.extend(layers.into_iter().map(|l| (l.to_string(), axes(&format!("{l}.{blender}")))));
    sets.push((String::new(), axes(blender)));
    sets
}

/// The three channels of a vector pass (`P.X` style or Blender's `<layer>.<Pass>.X`) and the Blender
/// layer they come from ("" for plain names). Every complete set is collected: a file with more than
/// one (two view layers, or plain and Blender names together) is ambiguous, and the error lists them
/// rather than picking one.
fn find_vector(
    names: &[String],
    short: &str,
    blender: &str,
) -> std::result::Result<Option<(String, [String; 3])>, String> {
    let mut found: Vec<(String, [String; 3])> = vector_sets(names, short, blender)
        .into_iter()
        .filter(|(_, set)| set.iter().all(|n| names.contains(n)))
        .collect();
    if found.len() > 1 {
        let sets: Vec<String> =
            found.iter().map(|(_, s)| s[0].trim_end_matches(".X").to_string() + ".X/Y/Z").collect();
        return Err(format!(
            "the file holds {} sets of {short} channels ({}): it must hold one G-buffer (render or export a single view layer)",
            found.len(),
            sets.join(", ")
        ));
    }
    Ok(found.pop())
}

/// Why no complete vector pass was found: the channels a partial set lacks (`missing channel N.Z (the
/// file has N.X, N.Y)`), or every name the pass may have when there is none of it at all.
fn missing_vector(names: &[String], short: &str, blender: &str) -> String {
    for (_, set) in vector_sets(names, short, blender) {
        let (have, lack): (Vec<&String>, Vec<&String>) = set.iter().partition(|n| names.contains(n));
        if !have.is_empty() {
            let list = |v: &[&String]| v.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", ");
            let plural = if lack.len() > 1 { "s" } else { "" };
            return format!("missing channel{plural} {} (the file has {})", list(&lack), list(&have));
        }
    }
    format!("missing channels {short}.X, {short}.Y, {short}.Z (or Blender's <layer>.{blender}.X/Y/Z)")
}

/// Most decoded bytes one byte of a file can hold under `compression`, about twice the best ratio each
/// codec reaches: RLE packs a run of 128 bytes into 2 (64); zlib (ZIP) at most about 1032 bytes into 1,
/// PXR24 4/3 of that after its 32-to-24-bit step; PIZ's Huffman codes with run lengths about 410; B44
/// 32 bytes of f16 into 3; DWA an 8 x 8 block into a DC value and an end-of-block code before zlib,
/// about 33000. (Measured on all-zero images: RLE 64, ZIP 1025, PIZ 409, PXR24 1364, B44A 10.7,
/// DWAB 9600.)
fn max_compression_ratio(compression: Compression) -> u64 {
    match compression {
        Compression::Uncompressed => 1,
        Compression::RLE => 128,
        Compression::B44 | Compression::B44A => 32,
        Compression::ZIP1 | Compression::ZIP16 | Compression::PXR24 | Compression::PIZ => 2048,
        _ => 1 << 16,
    }
}

/// Refuses a file whose headers declare more pixel data (largest level, every channel) than its size can
/// hold under the best ratio of its compression. The decoder allocates, and for f16 channels fills, every
/// channel of the image before it reads a block, so without this check a file of a few hundred bytes
/// that declares an 8192 x 8192 image with many channels makes it write gigabytes.
fn check_declared_bytes(path: &Path, file_bytes: u64, headers: &[::exr::meta::header::Header]) -> Result<()> {
    let (mut declared, mut limit) = (0u64, 0u64);
    for h in headers {
        let (w, hh) = (h.layer_size.0 as u64, h.layer_size.1 as u64);
        let bytes: u64 = h
            .channels
            .list
            .iter()
            .map(|c| {
                let (sx, sy) = (c.sampling.0.max(1) as u64, c.sampling.1.max(1) as u64);
                (w / sx) * (hh / sy) * c.sample_type.bytes_per_sample() as u64
            })
            .fold(0, u64::saturating_add);
        declared = declared.saturating_add(bytes);
        limit = limit.max(max_compression_ratio(h.compression));
    }
    let limit = file_bytes.saturating_mul(limit);
    if declared > limit {
        return Err(VkError::Limit {
            what: format!("{}: the pixel data the header declares, in bytes,", path.display()),
            value: declared,
            limit,
            hint: format!(
                " (the {file_bytes}-byte file cannot hold more with its compression: it is truncated or corrupt)"
            ),
        });
    }
    Ok(())
}

/// Refuses a tiled file whose full-resolution chunks declare another resolution level. exr 1.74 trusts
/// the tile coordinates a chunk declares, and a chunk in a level-0 slot of the offset table that names
/// level 1 trips a `debug_assert!` in its decoder ("line should have been filtered": a panic in debug
/// builds; release builds place the samples inside the image). The chunks are read, not decoded.
fn check_tile_levels(path: &Path, headers: &[::exr::meta::header::Header]) -> Result<()> {
    if !headers.iter().any(|h| matches!(h.blocks, ::exr::meta::BlockDescription::Tiles(_))) {
        return Ok(());
    }
    let file = std::fs::File::open(path).map_err(|e| VkError::io(path, e))?;
    let chunks = ::exr::block::read(std::io::BufReader::new(file), false)
        .and_then(|r| r.filter_chunks(false, |_, tile, _| tile.level_index == Vec2(0, 0)))
        .map_err(|e| exr_error(path, e))?;
    for chunk in chunks {
        let chunk = chunk.map_err(|e| exr_error(path, e))?;
        if let ::exr::block::chunk::CompressedBlock::Tile(tile) = &chunk.compressed_block {
            let level = tile.coordinates.level_index;
            if level != Vec2(0, 0) {
                return Err(bad(
                    path,
                    "file",
                    format!(
                        "a chunk of layer {} in the full-resolution part of the offset table declares \
                         resolution level ({}, {}): corrupt offset table or chunk",
                        chunk.layer_index, level.0, level.1
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Reads a G-buffer EXR. Sizes are checked from the header before any pixel is read.
pub fn read_gbuffer(path: &Path) -> Result<GBuffer> {
    let file = path.display().to_string();
    let file_bytes = crate::io::input_metadata(path)?.len();
    let meta = ::exr::meta::MetaData::read_from_file(path, false).map_err(|e| exr_error(path, e))?;
    let mut total_channels = 0;
    for h in &meta.headers {
        check_size(h.layer_size.0 as u32, h.layer_size.1 as u32, &file).map_err(|e| match e {
            VkError::Input { .. } if h.layer_size.0 == 0 || h.layer_size.1 == 0 => {
                bad(path, "size", format!("{}x{} is empty", h.layer_size.0, h.layer_size.1))
            }
            other => other,
        })?;
        if h.layer_size.0 > u32::MAX as usize || h.layer_size.1 > u32::MAX as usize {
            return Err(bad(path, "size", "dimensions overflow"));
        }
        if h.deep {
            return Err(bad(path, "file", "deep-data EXR files are not supported"));
        }
        total_channels += h.channels.list.len();
    }
    if total_channels > MAX_CHANNELS {
        return Err(VkError::Limit {
            what: format!("{file}: the channel count"),
            value: total_channels as u64,
            limit: MAX_CHANNELS as u64,
            hint: String::new(),
        });
    }
    check_declared_bytes(path, file_bytes, &meta.headers)?;
    check_tile_levels(path, &meta.headers)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .all_layers()
        .all_attributes()
        .from_file(path)
        .map_err(|e| exr_error(path, e))?;

    // Flatten layers into full channel names with their sizes.
    // Each channel's size, the pixel its data window starts at, and its samples.
    let mut channels: HashMap<String, (Vec2<usize>, Vec2<i32>, &FlatSamples)> = HashMap::new();
    let mut names = Vec::new();
    for layer in &image.layer_data {
        let origin = layer.attributes.layer_position;
        let prefix = layer.attributes.layer_name.as_ref().map(|t| t.to_string());
        for ch in &layer.channel_data.list {
            let name = match &prefix {
                Some(p) if !p.is_empty() => format!("{p}.{}", ch.name),
                _ => ch.name.to_string(),
            };
            let size = Vec2(layer.size.0 / ch.sampling.0.max(1), layer.size.1 / ch.sampling.1.max(1));
            names.push(name.clone());
            channels.insert(name, (size, origin, &ch.sample_data));
        }
    }
    let (pos_layer, pos) = find_vector(&names, "P", "Position")
        .map_err(|m| bad(path, "P", m))?
        .ok_or_else(|| bad(path, "P", missing_vector(&names, "P", "Position")))?;
    let (_, nrm) = find_vector(&names, "N", "Normal")
        .map_err(|m| bad(path, "N", m))?
        .ok_or_else(|| bad(path, "N", missing_vector(&names, "N", "Normal")))?;
    // The material index: Blender's IndexMA of the positions' layer, else the file's only material
    // channel (M or an IndexMA); several candidates and none of the positions' layer are ambiguous.
    let candidates: Vec<&String> = names
        .iter()
        .filter(|n| {
            n.as_str() == "M"
                || n.ends_with(".IndexMA.X")
                || n.as_str() == "IndexMA.X"
                || n.as_str() == "IndexMA"
        })
        .collect();
    let own = if pos_layer.is_empty() { None } else { Some(format!("{pos_layer}.IndexMA.X")) };
    let mat_name = match (own.filter(|o| names.contains(o)), candidates.as_slice()) {
        (Some(o), _) => Some(o),
        (None, []) => None,
        (None, [one]) => Some(one.to_string()),
        (None, many) => {
            let list: Vec<&str> = many.iter().map(|s| s.as_str()).collect();
            return Err(bad(
                path,
                "M",
                format!("several material-index channels ({}): the file must hold one", list.join(", ")),
            ));
        }
    };

    let (size, origin, _) = channels[&pos[0]];
    let (w, h) = (size.0, size.1);
    check_size(w as u32, h as u32, &file)?;
    let mut all: Vec<&String> = pos.iter().chain(nrm.iter()).collect();
    if let Some(m) = &mat_name {
        all.push(m);
    }
    for name in &all {
        let (s, o, data) = channels[*name];
        if o != origin {
            // Parts of a multi-part file may cover different pixels; samples are paired by index.
            return Err(bad(
                path,
                name,
                format!(
                    "data window starts at pixel ({}, {}) but {}'s starts at ({}, {}): the channels \
                     must cover the same pixels",
                    o.0, o.1, pos[0], origin.0, origin.1
                ),
            ));
        }
        if s != size || data.len() != w * h {
            return Err(bad(
                path,
                name,
                format!(
                    "channel is {}x{} ({} samples) but {} is {w}x{h}: mismatched channel sizes",
                    s.0,
                    s.1,
                    data.len(),
                    pos[0]
                ),
            ));
        }
    }
    let get = |name: &String| samples_f32(channels[name].2);
    let (px, py, pz) = (get(&pos[0]), get(&pos[1]), get(&pos[2]));
    let (nx, ny, nz) = (get(&nrm[0]), get(&nrm[1]), get(&nrm[2]));
    let n = w * h;
    let position: Vec<[f32; 3]> = (0..n).map(|i| [px[i], py[i], pz[i]]).collect();
    let normal: Vec<[f32; 3]> = (0..n).map(|i| [nx[i], ny[i], nz[i]]).collect();
    let mut material = vec![0u32; n];
    if let Some(m) = &mat_name {
        let mv = get(m);
        for i in 0..n {
            let v = mv[i];
            if is_background(position[i], normal[i]) {
                material[i] = if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < u32::MAX as f32 {
                    v as u32
                } else {
                    0
                };
                continue;
            }
            let (x, y) = (i % w, i / w);
            if !v.is_finite() || v < 0.0 {
                return Err(bad(
                    path,
                    m,
                    format!("pixel ({x}, {y}) has material index {v}: must be a non-negative integer"),
                ));
            }
            if v.fract() != 0.0 {
                return Err(bad(path, m, format!("pixel ({x}, {y}) has fractional material index {v}")));
            }
            if v >= 16_777_216.0 {
                return Err(bad(path, m, format!("pixel ({x}, {y}) has material index {v}, too large")));
            }
            material[i] = v as u32;
        }
    }
    Ok(GBuffer { width: w as u32, height: h as u32, position, normal, material })
}

/// Encodes a G-buffer as EXR bytes in vkphong's channel layout (`P.*`, `N.*`, `M`).
pub fn encode_gbuffer(g: &GBuffer) -> Result<Vec<u8>> {
    let n = g.len();
    let comp = |v: &[[f32; 3]], k: usize| FlatSamples::F32((0..n).map(|i| v[i][k]).collect());
    let list = SmallVec::from_vec(vec![
        AnyChannel::new("P.X", comp(&g.position, 0)),
        AnyChannel::new("P.Y", comp(&g.position, 1)),
        AnyChannel::new("P.Z", comp(&g.position, 2)),
        AnyChannel::new("N.X", comp(&g.normal, 0)),
        AnyChannel::new("N.Y", comp(&g.normal, 1)),
        AnyChannel::new("N.Z", comp(&g.normal, 2)),
        AnyChannel::new("M", FlatSamples::F32(g.material.iter().map(|&m| m as f32).collect())),
    ]);
    let image = Image::from_channels((g.width as usize, g.height as usize), AnyChannels::sort(list));
    let mut out = Cursor::new(Vec::new());
    image.write().to_buffered(&mut out).map_err(|e| VkError::Usage(format!("encoding EXR: {e}")))?;
    Ok(out.into_inner())
}

/// Writes a G-buffer EXR atomically.
pub fn write_gbuffer(path: &Path, g: &GBuffer) -> Result<()> {
    super::write_atomic(path, &encode_gbuffer(g)?)
}

/// Writes linear RGBA f32 pixels (A = coverage) as an EXR, atomically.
pub fn write_rgba(path: &Path, width: u32, height: u32, pixels: &[[f32; 4]]) -> Result<()> {
    super::write_atomic(path, &encode_rgba(width, height, pixels)?)
}

/// Encodes linear RGBA f32 pixels (A = coverage) as the bytes of an EXR file.
pub fn encode_rgba(width: u32, height: u32, pixels: &[[f32; 4]]) -> Result<Vec<u8>> {
    let n = width as usize * height as usize;
    if pixels.len() != n {
        return Err(VkError::Usage(format!("{} pixels for a {width}x{height} image", pixels.len())));
    }
    let ch = |k: usize| FlatSamples::F32(pixels.iter().map(|p| p[k]).collect());
    let list = SmallVec::from_vec(vec![
        AnyChannel::new("R", ch(0)),
        AnyChannel::new("G", ch(1)),
        AnyChannel::new("B", ch(2)),
        AnyChannel::new("A", ch(3)),
    ]);
    let image = Image::from_channels((width as usize, height as usize), AnyChannels::sort(list));
    let mut out = Cursor::new(Vec::new());
    image.write().to_buffered(&mut out).map_err(|e| VkError::Usage(format!("encoding EXR: {e}")))?;
    Ok(out.into_inner())
}

/// Reads an RGBA EXR written by [`write_rgba`] (for tests and round trips).
pub fn read_rgba(path: &Path) -> Result<(u32, u32, Vec<[f32; 4]>)> {
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| exr_error(path, e))?;
    let layer = &image.layer_data;
    let (w, h) = (layer.size.0, layer.size.1);
    let find = |name: &str| {
        layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == name)
            .map(|c| samples_f32(&c.sample_data))
            .ok_or_else(|| bad(path, name, "missing channel"))
    };
    let (r, g, b, a) = (find("R")?, find("G")?, find("B")?, find("A")?);
    let pixels = (0..w * h).map(|i| [r[i], g[i], b[i], a[i]]).collect();
    Ok((w as u32, h as u32, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes `bytes` to a file of this test process and returns its path.
    fn file(name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("vkphong-exr-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    /// Overwrites the `box2i` attribute `name` of an EXR header with (0, 0)..=`max`.
    fn patch_box(bytes: &mut [u8], name: &str, max: i32) {
        let key = [name.as_bytes(), b"\0box2i\0", &16u32.to_le_bytes()].concat();
        let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len();
        bytes[at..at + 16].copy_from_slice(&[0, 0, max, max].map(i32::to_le_bytes).concat());
    }

    /// A `side` x `side` G-buffer EXR (all background) with `encoding` and `extra` f16 channels.
    fn encode(side: usize, encoding: Encoding, extra: usize) -> Vec<u8> {
        let n = side * side;
        let mut list: Vec<AnyChannel<FlatSamples>> = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "M"]
            .into_iter()
            .map(|name| AnyChannel::new(name, FlatSamples::F32(vec![0.0; n])))
            .collect();
        for k in 0..extra {
            list.push(AnyChannel::new(format!("X{k:02}").as_str(), FlatSamples::F16(vec![f16::ZERO; n])));
        }
        let channels = AnyChannels::sort(SmallVec::from_vec(list));
        let image =
            Image::from_layer(Layer::new((side, side), LayerAttributes::default(), encoding, channels));
        let mut out = Cursor::new(Vec::new());
        image.write().to_buffered(&mut out).unwrap();
        out.into_inner()
    }

    #[test]
    fn a_100000_square_header_is_refused_from_the_header() {
        let mut bytes = encode_gbuffer(&GBuffer::new(2, 2).unwrap()).unwrap();
        patch_box(&mut bytes, "dataWindow", 99_999);
        patch_box(&mut bytes, "displayWindow", 99_999);
        let path = file("huge-window.exr", &bytes);
        match read_gbuffer(&path) {
            Err(e @ VkError::Limit { .. }) => {
                let e = e.to_string();
                assert!(e.contains("huge-window.exr") && e.contains("100000x100000"), "{e}");
                assert!(e.contains(&format!("above the limit of {}", crate::gbuffer::MAX_PIXELS)), "{e}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_tiny_file_declaring_a_large_image_is_refused_before_decoding() {
        // One tile as large as the largest image allowed, and 32 f16 channels the decoder would fill with
        // zeros (4 GiB) before it finds that the file holds one 1 x 1 tile.
        let side = (crate::gbuffer::MAX_PIXELS as f64).sqrt() as usize;
        let tile = Encoding {
            compression: Compression::RLE,
            blocks: Blocks::Tiles(Vec2(side, side)),
            line_order: LineOrder::Increasing,
        };
        let mut bytes = encode(1, tile, 32);
        patch_box(&mut bytes, "dataWindow", side as i32 - 1);
        patch_box(&mut bytes, "displayWindow", side as i32 - 1);
        let path = file("tiny-huge.exr", &bytes);
        match read_gbuffer(&path) {
            Err(e @ VkError::Limit { .. }) => {
                let e = e.to_string();
                let limit = 128 * bytes.len();
                assert!(e.contains("the pixel data the header declares"), "{e}");
                assert!(e.contains(&format!("above the limit of {limit} ")), "{e}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_tile_chunk_declaring_another_level_is_refused() {
        // A 4 x 3 image in 2 x 2 ZIP tiles whose first chunk says it is tile (0, 0) of level (1, 0): the
        // same byte size, so exr decodes it and, in a debug build, panicked.
        let encoding = Encoding {
            compression: Compression::ZIP1,
            blocks: Blocks::Tiles(Vec2(2, 2)),
            line_order: LineOrder::Increasing,
        };
        let mut g = GBuffer::new(4, 3).unwrap();
        g.normal.fill([0.0, 0.0, 1.0]);
        let (w, h) = (g.width as usize, g.height as usize);
        let comp = |v: &[[f32; 3]], k: usize| FlatSamples::F32(v.iter().map(|p| p[k]).collect());
        let list = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z"]
            .iter()
            .enumerate()
            .map(|(i, name)| AnyChannel::new(*name, comp(if i < 3 { &g.position } else { &g.normal }, i % 3)))
            .collect();
        let channels = AnyChannels::sort(SmallVec::from_vec(list));
        let image = Image::from_layer(Layer::new((w, h), LayerAttributes::default(), encoding, channels));
        let mut out = Cursor::new(Vec::new());
        image.write().to_buffered(&mut out).unwrap();
        let mut bytes = out.into_inner();
        let valid = file("tiles.exr", &bytes);
        assert_eq!(read_gbuffer(&valid).unwrap().background_count(), 0);
        // The header (attributes: name, type, size, value; then a zero byte) is followed by the offset
        // table; the first offset names the chunk of tile (0, 0): tile x, tile y, level x, level y.
        let offsets_at = {
            let mut at = 8;
            while bytes[at] != 0 {
                let name_end = at + bytes[at..].iter().position(|&b| b == 0).unwrap();
                let type_end = name_end + 1 + bytes[name_end + 1..].iter().position(|&b| b == 0).unwrap();
                let size = u32::from_le_bytes(bytes[type_end + 1..type_end + 5].try_into().unwrap()) as usize;
                at = type_end + 5 + size;
            }
            at + 1
        };
        let chunk = u64::from_le_bytes(bytes[offsets_at..offsets_at + 8].try_into().unwrap()) as usize;
        assert_eq!(&bytes[chunk..chunk + 16], &[0u8; 16], "tile (0, 0) of level (0, 0)");
        bytes[chunk + 8] = 1;
        let path = file("tile-level.exr", &bytes);
        let e = read_gbuffer(&path).unwrap_err().to_string();
        assert!(e.contains("tile-level.exr: file: a chunk of layer 0") && e.contains("level (1, 0)"), "{e}");
    }

    #[test]
    fn highly_compressed_files_still_load() {
        // All zeros: as compressible as a G-buffer gets.
        for compression in [Compression::RLE, Compression::ZIP16, Compression::PIZ, Compression::PXR24] {
            let encoding =
                Encoding { compression, blocks: Blocks::ScanLines, line_order: LineOrder::Increasing };
            let bytes = encode(256, encoding, 2);
            let path = file("zeros.exr", &bytes);
            let g = read_gbuffer(&path).unwrap_or_else(|e| panic!("{compression:?}: {e}"));
            assert_eq!((g.width, g.height, g.background_count()), (256, 256, 256 * 256));
        }
    }
}
