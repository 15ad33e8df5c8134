//! OpenEXR G-buffers and images.
//!
//! A G-buffer file holds `P.X P.Y P.Z` (world position), `N.X N.Y N.Z` (normal) and optionally `M`
//! (material index as a float holding an integer; 0 when absent). Blender's multilayer pass names are
//! accepted too: `<layer>.Position.X/Y/Z`, `<layer>.Normal.X/Y/Z` and `<layer>.IndexMA.X`.

use std::collections::HashMap;
use std::io::Cursor;
use std::path::Path;

use ::exr::block::reader::ChunksReader as _;
use ::exr::block::writer::ChunksWriter as _;
use ::exr::prelude::*;

use crate::error::{Error as VkError, Result};
use crate::gbuffer::{check_dimensions, check_size, is_background, GBuffer};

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

/// vkphong's own channel names.
const PLAIN_CHANNELS: [&str; 7] = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "M"];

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

/// Largest decoded chunk a file read a band at a time may have, in bytes (2 GiB): a band decodes and
/// holds every chunk it overlaps whole, so this, not the band size, bounds memory for a file stored in
/// huge tiles. (The in-memory reader holds the whole image anyway and needs no such limit.)
pub const MAX_CHUNK_BYTES: u64 = 1 << 31;

/// Refuses a file one of whose chunks decodes to more than [`MAX_CHUNK_BYTES`] (its block clipped to the
/// image, every channel of its part): a band read decodes and holds whole chunks.
fn check_chunk_bytes(file: &str, headers: &[::exr::meta::header::Header]) -> Result<()> {
    for h in headers {
        // A block's pixels, clipped to the image (a declared tile may be larger).
        let (w, hh) = (h.layer_size.0 as u64, h.layer_size.1 as u64);
        let pixels = match h.blocks {
            ::exr::meta::BlockDescription::Tiles(t) => {
                (t.tile_size.0 as u64).min(w) * (t.tile_size.1 as u64).min(hh)
            }
            ::exr::meta::BlockDescription::ScanLines => {
                (h.compression.scan_lines_per_block() as u64).min(hh) * w
            }
        };
        let bytes = pixels.saturating_mul(h.channels.bytes_per_pixel as u64);
        if bytes > MAX_CHUNK_BYTES {
            return Err(VkError::Limit {
                what: format!("{file}: one chunk's pixel data, in bytes,"),
                value: bytes,
                limit: MAX_CHUNK_BYTES,
                hint: " (a band read decodes and holds whole chunks: store the file in scan lines or smaller tiles)"
                    .into(),
            });
        }
    }
    Ok(())
}

/// Refuses a file whose chunks do not declare the block their slot of the offset table stands for:
/// the part, then the row (scan lines) or the tile and its resolution level. exr places a chunk where
/// the chunk says, so one that names another block would be read by a whole-file read and skipped by a
/// band read of its slot's rows (and a level-0 slot naming level 1 trips a `debug_assert!` in exr's
/// decoder). Only the offset tables and the first bytes of each chunk are read.
fn check_chunk_coordinates(path: &Path, file: &std::fs::File, meta: &::exr::meta::MetaData) -> Result<()> {
    use std::io::{BufRead, Read, Seek, SeekFrom};
    let len = file.metadata().map_err(|e| VkError::io(path, e))?.len();
    let mut r = std::io::BufReader::with_capacity(256, file);
    let eof = |e: std::io::Error| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            truncated(path, &e)
        } else {
            VkError::io(path, e)
        }
    };
    let word = |r: &mut std::io::BufReader<&std::fs::File>| -> Result<i32> {
        let mut b = [0u8; 4];
        r.read_exact(&mut b).map_err(eof)?;
        Ok(i32::from_le_bytes(b))
    };
    r.seek(SeekFrom::Start(0)).map_err(|e| VkError::io(path, e))?;
    let _magic = word(&mut r)?;
    let multipart = (word(&mut r)? >> 12) & 1 == 1;
    // Past the headers: each a list of (name, type, size, value) attributes ended by an empty name,
    // and in a multi-part file one more empty header.
    let mut name = Vec::new();
    for _ in 0..meta.headers.len() {
        loop {
            name.clear();
            r.by_ref().take(256).read_until(0, &mut name).map_err(eof)?;
            if name.last() != Some(&0) {
                return Err(bad(path, "file", "an attribute name of more than 255 bytes: corrupt header"));
            }
            if name.len() == 1 {
                break;
            }
            name.clear();
            r.by_ref().take(256).read_until(0, &mut name).map_err(eof)?;
            let size = word(&mut r)?;
            if size < 0 {
                return Err(bad(path, "file", format!("an attribute of {size} bytes: corrupt header")));
            }
            r.seek_relative(size as i64).map_err(|e| VkError::io(path, e))?;
        }
    }
    if multipart {
        r.seek_relative(1).map_err(|e| VkError::io(path, e))?;
    }
    let mut tables: Vec<Vec<u64>> = Vec::with_capacity(meta.headers.len());
    for h in &meta.headers {
        if (h.chunk_count as u64).saturating_mul(8) > len {
            return Err(truncated(path, &format!("an offset table of {} chunks", h.chunk_count)));
        }
        let mut table = vec![0u64; h.chunk_count];
        for t in &mut table {
            let mut b = [0u8; 8];
            r.read_exact(&mut b).map_err(eof)?;
            *t = u64::from_le_bytes(b);
        }
        tables.push(table);
    }
    for (part, (h, table)) in meta.headers.iter().zip(&tables).enumerate() {
        let lines = h.compression.scan_lines_per_block() as i64;
        for (slot, tile) in h.blocks_increasing_y_order().enumerate() {
            let Some(&offset) = table.get(slot) else {
                return Err(truncated(path, &format!("part {part} has fewer chunks than blocks")));
            };
            if offset >= len {
                return Err(truncated(path, &format!("chunk {slot} of part {part} starts at byte {offset}")));
            }
            r.seek(SeekFrom::Start(offset)).map_err(|e| VkError::io(path, e))?;
            if multipart {
                let declared = word(&mut r)?;
                if declared != part as i32 {
                    return Err(bad(
                        path,
                        "file",
                        format!(
                            "a chunk of layer {part} in slot {slot} of the offset table declares layer \
                             {declared}: corrupt offset table or chunk"
                        ),
                    ));
                }
            }
            let (t, l) = (tile.location.tile_index, tile.location.level_index);
            match h.blocks {
                ::exr::meta::BlockDescription::ScanLines => {
                    let y = word(&mut r)? as i64;
                    let expected = h.own_attributes.layer_position.1 as i64 + t.1 as i64 * lines;
                    if y != expected {
                        return Err(bad(
                            path,
                            "file",
                            format!(
                                "a chunk of layer {part} in slot {slot} of the offset table declares row \
                                 {y}, but the slot is row {expected}: corrupt offset table or chunk"
                            ),
                        ));
                    }
                }
                ::exr::meta::BlockDescription::Tiles(_) => {
                    let declared = [word(&mut r)?, word(&mut r)?, word(&mut r)?, word(&mut r)?];
                    let expected = [t.0, t.1, l.0, l.1].map(|v| v as i64);
                    if declared.map(|v| v as i64) != expected {
                        return Err(bad(
                            path,
                            "file",
                            format!(
                                "a chunk of layer {part} in slot {slot} of the offset table declares tile \
                                 ({}, {}) of resolution level ({}, {}), but the slot is tile ({}, {}) of \
                                 level ({}, {}): corrupt offset table or chunk",
                                declared[0],
                                declared[1],
                                declared[2],
                                declared[3],
                                expected[0],
                                expected[1],
                                expected[2],
                                expected[3]
                            ),
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Reads a G-buffer EXR into memory. Sizes are checked from the header before any pixel is read, and
/// the G-buffer must hold at most [`MAX_PIXELS`](crate::gbuffer::MAX_PIXELS) pixels; larger files are
/// read a band of rows at a time through [`GBufferFile`].
pub fn read_gbuffer(path: &Path) -> Result<GBuffer> {
    let f = GBufferFile::open_with(path, true)?;
    f.read_rows(0, f.height)
}

/// Where one channel lives in the file: its part (header), its index in that part's channel list, and
/// its sample type; with its size, the pixel its data window starts at and its subsampling.
#[derive(Clone, Debug)]
struct Source {
    name: String,
    layer: usize,
    channel: usize,
    sample_type: SampleType,
    size: Vec2<usize>,
    origin: Vec2<i32>,
    sampling: Vec2<usize>,
}

/// A G-buffer EXR opened for reading by rows. [`GBufferFile::open`] reads and checks the headers and
/// finds the channels, without reading a pixel; [`GBufferFile::read_rows`] decodes only the chunks
/// that hold the rows asked for. So a G-buffer of any size is shaded band by band in bounded host
/// memory (`vkphong shade` does this), and [`read_gbuffer`] is the same reader asked for every row.
#[derive(Debug)]
pub struct GBufferFile {
    path: std::path::PathBuf,
    /// The file opened once: every band reads the file `open` checked, even if another is renamed
    /// over its path meanwhile (a renderer writing its next frame). One band reads at a time.
    handle: std::sync::Mutex<std::fs::File>,
    width: u32,
    height: u32,
    /// P.X, P.Y, P.Z, N.X, N.Y, N.Z.
    vectors: [Source; 6],
    material: Option<Source>,
}

impl GBufferFile {
    /// Opens a G-buffer EXR of any size up to [`MAX_DIMENSION`](crate::gbuffer::MAX_DIMENSION) per
    /// side. Every check of the headers and channels [`read_gbuffer`] makes is made here.
    pub fn open(path: &Path) -> Result<Self> {
        Self::open_with(path, false)
    }

    /// The file's width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// The file's height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// `capped`: refuse files of more than `MAX_PIXELS` pixels (in-memory reading).
    fn open_with(path: &Path, capped: bool) -> Result<Self> {
        let file = path.display().to_string();
        if !crate::io::input_metadata(path)?.is_file() {
            // Opening a pipe without a writer blocks; with one, the bands could not seek back.
            return Err(bad(
                path,
                "file",
                "is not a regular file: a G-buffer is read in bands, which needs a seekable file",
            ));
        }
        let handle = std::fs::File::open(path).map_err(|e| VkError::io(path, e))?;
        let file_bytes = handle.metadata().map_err(|e| VkError::io(path, e))?.len();
        let meta = ::exr::meta::MetaData::read_from_buffered(std::io::BufReader::new(&handle), false)
            .map_err(|e| exr_error(path, e))?;
        let mut total_channels = 0;
        for h in &meta.headers {
            let (w, hh) = (h.layer_size.0 as u32, h.layer_size.1 as u32);
            let checked = if capped { check_size(w, hh, &file) } else { check_dimensions(w, hh, &file) };
            checked.map_err(|e| match e {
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
        if !capped {
            check_chunk_bytes(&file, &meta.headers)?;
        }
        check_chunk_coordinates(path, &handle, &meta)?;

        // Every channel under its full name (the part's name, if any, then the channel's), with its
        // size, the pixel its data window starts at, and where it is stored.
        let mut channels: HashMap<String, Source> = HashMap::new();
        let mut names = Vec::new();
        // In a multi-part file every part has a name, and a part may hold vkphong's plain channels
        // (`P.X` in a part named `geometry`): those are found under their plain names too, unless two
        // parts hold the same one.
        let mut plain_in: HashMap<String, String> = HashMap::new();
        for (layer, h) in meta.headers.iter().enumerate() {
            let origin = h.own_attributes.layer_position;
            let prefix = h.own_attributes.layer_name.as_ref().map(|t| t.to_string());
            for (channel, ch) in h.channels.list.iter().enumerate() {
                let name = match &prefix {
                    Some(p) if !p.is_empty() => format!("{p}.{}", ch.name),
                    _ => ch.name.to_string(),
                };
                let sampling = Vec2(ch.sampling.0.max(1), ch.sampling.1.max(1));
                let size = Vec2(h.layer_size.0 / sampling.0, h.layer_size.1 / sampling.1);
                names.push(name.clone());
                let source = Source {
                    name: name.clone(),
                    layer,
                    channel,
                    sample_type: ch.sample_type,
                    size,
                    origin,
                    sampling,
                };
                let plain = ch.name.to_string();
                if let Some(part) =
                    prefix.as_ref().filter(|p| !p.is_empty() && PLAIN_CHANNELS.contains(&plain.as_str()))
                {
                    if let Some(other) = plain_in.insert(plain.clone(), part.clone()) {
                        return Err(bad(
                            path,
                            &plain,
                            format!(
                                "is in two parts, {other:?} and {part:?}: the file must hold one G-buffer"
                            ),
                        ));
                    }
                    if let std::collections::hash_map::Entry::Vacant(e) = channels.entry(plain.clone()) {
                        names.push(plain);
                        e.insert(source.clone());
                    }
                }
                channels.insert(name, source);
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

        let (size, origin) = (channels[&pos[0]].size, channels[&pos[0]].origin);
        let (w, h) = (size.0, size.1);
        if capped {
            check_size(w as u32, h as u32, &file)?;
        } else {
            check_dimensions(w as u32, h as u32, &file)?;
        }
        let mut all: Vec<&String> = pos.iter().chain(nrm.iter()).collect();
        if let Some(m) = &mat_name {
            all.push(m);
        }
        for name in &all {
            let Source { size: s, origin: o, sampling, .. } = &channels[*name];
            if *o != origin {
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
            if *s != size {
                return Err(bad(
                    path,
                    name,
                    format!(
                        "channel is {}x{} ({} samples) but {} is {w}x{h}: mismatched channel sizes",
                        s.0,
                        s.1,
                        s.0 * s.1,
                        pos[0]
                    ),
                ));
            }
            if *sampling != Vec2(1, 1) {
                return Err(bad(
                    path,
                    name,
                    format!(
                        "channel is subsampled ({} x {}): G-buffer channels must hold one sample per pixel",
                        sampling.0, sampling.1
                    ),
                ));
            }
        }
        let source = |name: &String| channels[name].clone();
        Ok(GBufferFile {
            path: path.to_path_buf(),
            handle: std::sync::Mutex::new(handle),
            width: w as u32,
            height: h as u32,
            vectors: [&pos[0], &pos[1], &pos[2], &nrm[0], &nrm[1], &nrm[2]].map(source),
            material: mat_name.as_ref().map(source),
        })
    }

    /// Reads rows `y0 .. y0 + rows` (row 0 at the top) as a `width` x `rows` G-buffer, decoding only
    /// the chunks that hold them. Material indices are checked as [`read_gbuffer`] checks them, and an
    /// error names the pixel in the whole image's coordinates.
    pub fn read_rows(&self, y0: u32, rows: u32) -> Result<GBuffer> {
        let path = self.path.as_path();
        if rows == 0 || y0.checked_add(rows).is_none_or(|end| end > self.height) {
            return Err(VkError::Usage(format!(
                "{}: rows {y0} + {rows} are outside the G-buffer's {} rows",
                path.display(),
                self.height
            )));
        }
        let w = self.width as usize;
        let (first, end) = (y0 as usize, (y0 + rows) as usize);
        let n = w * rows as usize;
        // P.X .. N.Z, then M (which stays 0 when absent).
        let sources: Vec<&Source> = self.vectors.iter().chain(self.material.iter()).collect();
        let handle = self.handle.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let planes = read_planes(path, &handle, &sources, w, first, end)?;
        let position: Vec<[f32; 3]> = (0..n).map(|i| [planes[0][i], planes[1][i], planes[2][i]]).collect();
        let normal: Vec<[f32; 3]> = (0..n).map(|i| [planes[3][i], planes[4][i], planes[5][i]]).collect();
        let mut material = vec![0u32; n];
        if let Some(m) = &self.material {
            let mv = &planes[6];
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
                let (x, y) = (i % w, first + i / w);
                let m = &m.name;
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
        Ok(GBuffer { width: self.width, height: rows, position, normal, material })
    }
}

/// The samples of channels `sources` in rows `first .. end` of a `w`-pixel-wide file, one plane (as
/// f32, row-major) per source, decoding only the chunks that hold those rows. Pixels no chunk covers
/// stay 0.
fn read_planes(
    path: &Path,
    handle: &std::fs::File,
    sources: &[&Source],
    w: usize,
    first: usize,
    end: usize,
) -> Result<Vec<Vec<f32>>> {
    let n = w * (end - first);
    let mut planes = vec![vec![0.0f32; n]; sources.len()];
    let layers: Vec<usize> = sources.iter().map(|s| s.layer).collect();
    use std::io::Seek as _;
    let mut handle = handle;
    handle.rewind().map_err(|e| VkError::io(path, e))?;
    let chunks = ::exr::block::read(std::io::BufReader::new(handle), false)
        .and_then(|r| {
            r.filter_chunks(false, |_, tile, block| {
                tile.level_index == Vec2(0, 0)
                    && layers.contains(&block.layer)
                    && block.pixel_position.1 < end
                    && block.pixel_position.1 + block.pixel_size.1 > first
            })
        })
        .map_err(|e| exr_error(path, e))?;
    let meta = chunks.meta_data().clone();
    for chunk in chunks {
        let chunk = chunk.map_err(|e| exr_error(path, e))?;
        let block = ::exr::block::UncompressedBlock::decompress_chunk(chunk, &meta, false)
            .map_err(|e| exr_error(path, e))?;
        if block.index.level != Vec2(0, 0) {
            continue;
        }
        let header = &meta.headers[block.index.layer];
        for line in block.lines(&header.channels) {
            let at = line.location;
            let y = at.position.1;
            if y < first || y >= end {
                continue;
            }
            for (plane, s) in sources.iter().enumerate() {
                if s.layer != at.layer || s.channel != at.channel {
                    continue;
                }
                let x = at.position.0;
                if x + at.sample_count > w {
                    return Err(truncated(path, &format!("a line of {} reaches past the image", s.name)));
                }
                let start = (y - first) * w + x;
                read_line(line, s.sample_type, &mut planes[plane][start..start + at.sample_count])
                    .map_err(|e| exr_error(path, e))?;
            }
        }
    }
    Ok(planes)
}

/// The checks [`GBufferFile::open`] makes of a hostile file before exr decodes it (declared bytes
/// against the file's size, chunk coordinates against their slots), for the RGBA readers. Returns the
/// file's metadata.
fn check_hostile_rgba(path: &Path) -> Result<::exr::meta::MetaData> {
    let handle = std::fs::File::open(path).map_err(|e| VkError::io(path, e))?;
    let file_bytes = handle.metadata().map_err(|e| VkError::io(path, e))?.len();
    let meta = ::exr::meta::MetaData::read_from_buffered(std::io::BufReader::new(&handle), false)
        .map_err(|e| exr_error(path, e))?;
    check_declared_bytes(path, file_bytes, &meta.headers)?;
    check_chunk_coordinates(path, &handle, &meta)?;
    Ok(meta)
}

/// Reads rows `y0 .. y0 + rows` of an RGBA EXR (as [`write_rgba_rows`] writes it: channels R, G, B,
/// A in its first part), decoding only the chunks that hold them. Returns the image's width and
/// height and the rows' pixels.
pub fn read_rgba_rows(path: &Path, y0: u32, rows: u32) -> Result<(u32, u32, Vec<[f32; 4]>)> {
    let meta = check_hostile_rgba(path)?;
    let h = meta.headers.first().ok_or_else(|| bad(path, "file", "no image part"))?;
    let (w, height) = (h.layer_size.0, h.layer_size.1);
    check_dimensions(w as u32, height as u32, &path.display().to_string())?;
    if rows == 0 || y0 as usize + rows as usize > height {
        return Err(VkError::Usage(format!(
            "{}: rows {y0} + {rows} are outside the image's {height} rows",
            path.display()
        )));
    }
    let sources = ["R", "G", "B", "A"]
        .map(|name| {
            let channel = h.channels.list.iter().position(|c| c.name.to_string() == name);
            if channel.is_some_and(|c| h.channels.list[c].sampling != Vec2(1, 1)) {
                return Err(bad(
                    path,
                    name,
                    "channel is subsampled: RGBA rows are read at one sample per pixel",
                ));
            }
            channel
                .map(|channel| Source {
                    name: name.into(),
                    layer: 0,
                    channel,
                    sample_type: h.channels.list[channel].sample_type,
                    size: Vec2(w, height),
                    origin: h.own_attributes.layer_position,
                    sampling: Vec2(1, 1),
                })
                .ok_or_else(|| bad(path, name, "missing channel"))
        })
        .into_iter()
        .collect::<Result<Vec<Source>>>()?;
    let refs: Vec<&Source> = sources.iter().collect();
    let handle = std::fs::File::open(path).map_err(|e| VkError::io(path, e))?;
    let planes = read_planes(path, &handle, &refs, w, y0 as usize, y0 as usize + rows as usize)?;
    let pixels =
        (0..w * rows as usize).map(|i| [planes[0][i], planes[1][i], planes[2][i], planes[3][i]]).collect();
    Ok((w as u32, height as u32, pixels))
}

/// One line of a channel's samples, as f32, into `dst` (f16 widened, u32 converted).
fn read_line(
    line: ::exr::block::lines::LineRef<'_>,
    t: SampleType,
    dst: &mut [f32],
) -> ::exr::error::UnitResult {
    match t {
        SampleType::F32 => line.read_samples_into_slice(dst),
        SampleType::F16 => {
            for (d, v) in dst.iter_mut().zip(line.read_samples::<f16>()) {
                *d = v?.to_f32();
            }
            Ok(())
        }
        SampleType::U32 => {
            for (d, v) in dst.iter_mut().zip(line.read_samples::<u32>()) {
                *d = v? as f32;
            }
            Ok(())
        }
    }
}

/// Encodes a G-buffer as EXR bytes in vkphong's channel layout (`P.*`, `N.*`, `M`).
pub fn encode_gbuffer(g: &GBuffer) -> Result<Vec<u8>> {
    g.check_layout("<gbuffer>")?;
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

/// Writes a `width` x `height` linear RGBA f32 EXR (A = coverage) whose rows come from `rows`, asked
/// for consecutive bands from the top: `rows(y0)` returns the pixels of rows `y0 .. y0 + k` for some
/// `k >= 1` (`k * width` of them, row-major). Only one band is held at a time, so an image of any size
/// is written in bounded memory. The rows go to a temporary file beside `path` (RLE scan lines), which
/// is renamed over `path` once every row is written; on any error, the temporary file is removed and
/// `path` is untouched.
pub fn write_rgba_rows(
    path: &Path,
    width: u32,
    height: u32,
    rows: &mut dyn FnMut(u32) -> Result<Vec<[f32; 4]>>,
) -> Result<()> {
    write_rows(path, width, height, ["R", "G", "B", "A"], rows)
}

/// Writes a G-buffer EXR in vkphong's channel layout (`P.*`, `N.*`, `M`) band by band, as
/// [`write_rgba_rows`] writes an image: `rows(y0)` returns the G-buffer of rows `y0 .. y0 + k` (its
/// width `width`, its height `k >= 1`).
pub fn write_gbuffer_rows(
    path: &Path,
    width: u32,
    height: u32,
    rows: &mut dyn FnMut(u32) -> Result<GBuffer>,
) -> Result<()> {
    let names = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "M"];
    write_rows(path, width, height, names, &mut |y0| {
        let g = rows(y0)?;
        g.check_layout("<gbuffer band>")?;
        if g.width != width {
            return Err(VkError::Usage(format!(
                "a band {} pixels wide for a {width}-pixel-wide G-buffer",
                g.width
            )));
        }
        Ok((0..g.len())
            .map(|i| {
                let (p, n) = (g.position[i], g.normal[i]);
                [p[0], p[1], p[2], n[0], n[1], n[2], g.material[i] as f32]
            })
            .collect())
    })
}

/// Writes f32 channels `names` (in pixel order) band by band through a temporary file (see
/// [`write_rgba_rows`]).
fn write_rows<const N: usize>(
    path: &Path,
    width: u32,
    height: u32,
    names: [&str; N],
    rows: &mut dyn FnMut(u32) -> Result<Vec<[f32; N]>>,
) -> Result<()> {
    let (tmp, file) = super::create_temp_beside(path, "rows")?;
    let result = write_rows_to(file, path, width, height, names, rows)
        .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| VkError::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    super::finish_temporary(&tmp);
    result
}

/// Writes the (temporary) file `file`; I/O errors name `shown`, the output the user asked for.
fn write_rows_to<const N: usize>(
    file: std::fs::File,
    shown: &Path,
    width: u32,
    height: u32,
    names: [&str; N],
    rows: &mut dyn FnMut(u32) -> Result<Vec<[f32; N]>>,
) -> Result<()> {
    let w = width as usize;
    // The file lists channels in alphabetical order; `order[k]` is the pixel component of channel k.
    let mut order: Vec<usize> = (0..N).collect();
    order.sort_by_key(|&k| names[k]);
    let list = order.iter().map(|&k| ChannelDescription::named(names[k], SampleType::F32)).collect();
    let mut header = ::exr::meta::header::Header::new(Text::from("rows"), (w, height as usize), list)
        .with_encoding(Compression::RLE, ::exr::meta::BlockDescription::ScanLines, LineOrder::Increasing);
    header.own_attributes.layer_name = None;
    let mut out = std::io::BufWriter::new(file);
    // The band in hand: its first row and its pixels. A failure of `rows` is kept here and ends the
    // write (exr's callbacks cannot return it).
    let (mut band_y0, mut band): (u32, Vec<[f32; N]>) = (0, Vec::new());
    let mut failure: Option<VkError> = None;
    let written = ::exr::block::write(&mut out, SmallVec::from_vec(vec![header]), true, |meta, chunks| {
        let mut compressor = chunks.sequential_blocks_compressor(&meta);
        let channels = meta.headers[0].channels.clone();
        for (index_in_header, block) in meta.enumerate_ordered_header_block_indices() {
            let data =
                ::exr::block::UncompressedBlock::collect_block_data_from_lines(&channels, block, |line| {
                    let y = line.location.position.1 as u32;
                    while failure.is_none() && y >= band_y0 + (band.len() / w.max(1)) as u32 {
                        let next = band_y0 + (band.len() / w.max(1)) as u32;
                        match rows(next) {
                            Ok(px) if !px.is_empty() && px.len() % w == 0 => {
                                band_y0 = next;
                                band = px;
                            }
                            Ok(px) => {
                                failure = Some(VkError::Usage(format!(
                                    "row {next}: {} pixels is not a whole number of {w}-pixel rows",
                                    px.len()
                                )))
                            }
                            Err(e) => failure = Some(e),
                        }
                    }
                    if failure.is_some() {
                        return;
                    }
                    let component = order[line.location.channel];
                    let start = (y - band_y0) as usize * w + line.location.position.0;
                    let row = &band[start..start + line.location.sample_count];
                    if let Err(e) = line.write_samples(|i| row[i][component]) {
                        failure = Some(VkError::Usage(format!("encoding EXR: {e}")));
                    }
                });
            if failure.is_some() {
                return Err(::exr::error::Error::Aborted);
            }
            compressor
                .compress_block(index_in_header, ::exr::block::UncompressedBlock { index: block, data })?;
        }
        Ok(())
    });
    if let Some(e) = failure {
        return Err(e);
    }
    written.map_err(|e| match e {
        ::exr::error::Error::Io(io) => VkError::io(shown, io),
        other => VkError::Usage(format!("encoding EXR: {other}")),
    })?;
    let file = out.into_inner().map_err(|e| VkError::io(shown, e.into_error()))?;
    file.sync_all().map_err(|e| VkError::io(shown, e))
}

/// Reads an RGBA EXR written by [`write_rgba`] (for tests and round trips).
pub fn read_rgba(path: &Path) -> Result<(u32, u32, Vec<[f32; 4]>)> {
    check_hostile_rgba(path)?;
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

    #[test]
    fn a_gbuffer_whose_planes_do_not_match_its_size_is_not_encoded() {
        let g = GBuffer { width: 2, height: 2, ..Default::default() };
        assert!(encode_gbuffer(&g).is_err());
    }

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

    /// A 1 x 1 file (plus `extra` f16 channels) stored as one tile of `side` x `side`, whose header
    /// then declares a `side` x `side` image: a tiny file that claims a huge one.
    fn one_tile_declaring(side: usize, compression: Compression, extra: usize) -> Vec<u8> {
        let tile = Encoding {
            compression,
            blocks: Blocks::Tiles(Vec2(side, side)),
            line_order: LineOrder::Increasing,
        };
        let mut bytes = encode(1, tile, extra);
        patch_box(&mut bytes, "dataWindow", side as i32 - 1);
        patch_box(&mut bytes, "displayWindow", side as i32 - 1);
        bytes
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
        let bytes = one_tile_declaring(side, Compression::RLE, 32);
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
        let offsets_at = offsets_at(&bytes);
        let chunk = u64::from_le_bytes(bytes[offsets_at..offsets_at + 8].try_into().unwrap()) as usize;
        assert_eq!(&bytes[chunk..chunk + 16], &[0u8; 16], "tile (0, 0) of level (0, 0)");
        bytes[chunk + 8] = 1;
        let path = file("tile-level.exr", &bytes);
        let e = read_gbuffer(&path).unwrap_err().to_string();
        assert!(e.contains("tile-level.exr: file: a chunk of layer 0") && e.contains("level (1, 0)"), "{e}");
    }

    /// A G-buffer in which every pixel differs, with some background pixels and materials 0 to 3.
    fn varied(w: u32, h: u32) -> GBuffer {
        let mut g = GBuffer::new(w, h).unwrap();
        for i in 0..g.len() {
            let (x, y) = ((i % w as usize) as f32, (i / w as usize) as f32);
            g.position[i] = [x * 0.5, y * 0.25, x - y];
            g.normal[i] = if i % 11 == 0 { [0.0; 3] } else { [x.sin(), y.cos(), 1.0] };
            g.material[i] = (i % 4) as u32;
        }
        g
    }

    /// Rows `y0 .. y0 + rows` of `g`.
    fn rows_of(g: &GBuffer, y0: u32, rows: u32) -> GBuffer {
        let (a, b) = ((y0 * g.width) as usize, ((y0 + rows) * g.width) as usize);
        GBuffer {
            width: g.width,
            height: rows,
            position: g.position[a..b].to_vec(),
            normal: g.normal[a..b].to_vec(),
            material: g.material[a..b].to_vec(),
        }
    }

    /// `g` written with exr's own writer in `encoding`, its channels split over the parts `parts` (each
    /// a part name, or "" for a single unnamed part, and the channels it holds under their names there).
    fn encode_parts(g: &GBuffer, encoding: Encoding, parts: &[(&str, &[(&str, &str)])]) -> Vec<u8> {
        let n = g.len();
        let plane = |full: &str| -> Vec<f32> {
            (0..n)
                .map(|i| match full {
                    "P.X" => g.position[i][0],
                    "P.Y" => g.position[i][1],
                    "P.Z" => g.position[i][2],
                    "N.X" => g.normal[i][0],
                    "N.Y" => g.normal[i][1],
                    "N.Z" => g.normal[i][2],
                    _ => g.material[i] as f32,
                })
                .collect()
        };
        let size = (g.width as usize, g.height as usize);
        let layers: Vec<Layer<AnyChannels<FlatSamples>>> = parts
            .iter()
            .map(|(name, channels)| {
                let list = channels
                    .iter()
                    .map(|(own, full)| AnyChannel::new(*own, FlatSamples::F32(plane(full))))
                    .collect();
                let attributes =
                    if name.is_empty() { LayerAttributes::default() } else { LayerAttributes::named(*name) };
                Layer::new(size, attributes, encoding, AnyChannels::sort(SmallVec::from_vec(list)))
            })
            .collect();
        let image = Image::from_layers(ImageAttributes::new(IntegerBounds::from_dimensions(size)), layers);
        let mut out = Cursor::new(Vec::new());
        image.write().to_buffered(&mut out).unwrap();
        out.into_inner()
    }

    #[test]
    fn rows_read_band_by_band_are_the_file_read_whole() {
        let g = varied(37, 29);
        let plain: &[(&str, &str)] = &[
            ("P.X", "P.X"),
            ("P.Y", "P.Y"),
            ("P.Z", "P.Z"),
            ("N.X", "N.X"),
            ("N.Y", "N.Y"),
            ("N.Z", "N.Z"),
            ("M", "M"),
        ];
        let encoding = |compression, blocks, line_order| Encoding { compression, blocks, line_order };
        let files = [
            (
                "tiles",
                encoding(Compression::RLE, Blocks::Tiles(Vec2(7, 5)), LineOrder::Increasing),
                vec![("", plain)],
            ),
            (
                "zip16",
                encoding(Compression::ZIP16, Blocks::ScanLines, LineOrder::Decreasing),
                vec![("", plain)],
            ),
            (
                "piz",
                encoding(Compression::PIZ, Blocks::Tiles(Vec2(16, 16)), LineOrder::Unspecified),
                vec![("", plain)],
            ),
        ];
        // Two parts, "P" and "N", each holding X, Y and Z (so P.X and N.X), and no material channel.
        let p_part: &[(&str, &str)] = &[("X", "P.X"), ("Y", "P.Y"), ("Z", "P.Z")];
        let n_part: &[(&str, &str)] = &[("X", "N.X"), ("Y", "N.Y"), ("Z", "N.Z")];
        let zip = encoding(Compression::ZIP1, Blocks::ScanLines, LineOrder::Increasing);
        let mut no_material = g.clone();
        no_material.material.fill(0);
        let mut cases: Vec<(String, Vec<u8>, &GBuffer)> = files
            .iter()
            .map(|(name, e, parts)| (name.to_string(), encode_parts(&g, *e, parts), &g))
            .collect();
        cases.push((
            "two parts".into(),
            encode_parts(&g, zip, &[("P", p_part), ("N", n_part)]),
            &no_material,
        ));
        for (name, bytes, expected) in &cases {
            let path = file(&format!("rows-{}.exr", name.replace(' ', "-")), bytes);
            assert_eq!(&read_gbuffer(&path).unwrap_or_else(|e| panic!("{name}: {e}")), *expected, "{name}");
            let f = GBufferFile::open(&path).unwrap();
            assert_eq!((f.width(), f.height()), (37, 29));
            for (y0, rows) in [(0, 29), (0, 1), (4, 9), (28, 1), (13, 16)] {
                let band = f.read_rows(y0, rows).unwrap_or_else(|e| panic!("{name}: {e}"));
                assert_eq!(band, rows_of(expected, y0, rows), "{name}: rows {y0} + {rows}");
            }
            for (y0, rows) in [(20, 10), (0, 0), (29, 1), (u32::MAX, 2)] {
                let e = f.read_rows(y0, rows).expect_err("outside the file").to_string();
                assert!(e.contains("outside the G-buffer's 29 rows"), "{e}");
            }
        }
        // write_gbuffer_rows, in uneven bands, writes what read_gbuffer reads back.
        let path =
            std::env::temp_dir().join(format!("vkphong-exr-tests-{}/written-rows.exr", std::process::id()));
        let mut asked = Vec::new();
        write_gbuffer_rows(&path, 37, 29, &mut |y0| {
            asked.push(y0);
            Ok(rows_of(&g, y0, (y0 % 7 + 1).min(29 - y0)))
        })
        .unwrap();
        assert_eq!(asked, vec![0, 1, 3, 7, 8, 10, 14, 15, 17, 21, 22, 24, 28], "each band follows the last");
        assert_eq!(read_gbuffer(&path).unwrap(), g);
        let (w, h, rgba) = {
            let path = path.with_file_name("written-rgba.exr");
            let px: Vec<[f32; 4]> = (0..g.len()).map(|i| [i as f32, g.position[i][0], -1.5, 0.25]).collect();
            write_rgba_rows(&path, 37, 29, &mut |y0| {
                Ok(px[(y0 * 37) as usize..((y0 + 2).min(29) * 37) as usize].to_vec())
            })
            .unwrap();
            assert_eq!(read_rgba(&path).unwrap().2, px, "read whole");
            let (w, h, rows) = read_rgba_rows(&path, 10, 3).unwrap();
            assert_eq!(rows, px[370..481].to_vec(), "rows 10 to 12");
            (w, h, rows)
        };
        assert_eq!((w, h, rgba.len()), (37, 29, 111));
    }

    #[test]
    fn a_band_that_fails_leaves_no_file() {
        let g = varied(8, 6);
        let path =
            std::env::temp_dir().join(format!("vkphong-exr-tests-{}/failed-rows.exr", std::process::id()));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        let _ = std::fs::remove_file(&path);
        let e = write_gbuffer_rows(&path, 8, 6, &mut |y0| {
            if y0 < 4 {
                Ok(rows_of(&g, y0, 2))
            } else {
                Err(VkError::Usage("band 3 failed".into()))
            }
        })
        .expect_err("the third band fails");
        assert!(e.to_string().contains("band 3 failed"), "{e}");
        let e = write_rgba_rows(&path, 8, 6, &mut |_| Ok(vec![[0.0; 4]; 5])).expect_err("5 pixels");
        assert!(e.to_string().contains("not a whole number of 8-pixel rows"), "{e}");
        assert!(!path.exists());
        let leftovers: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(".failed-rows.exr.tmp"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }

    #[test]
    fn a_bad_material_index_is_named_in_the_whole_image() {
        let mut g = varied(9, 30);
        g.normal.fill([0.0, 0.0, 1.0]);
        // An M channel with 2.5 at pixel (3, 20).
        let m: Vec<f32> = (0..g.len()).map(|i| if i == 20 * 9 + 3 { 2.5 } else { 1.0 }).collect();
        let mut list: Vec<AnyChannel<FlatSamples>> = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z"]
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let v =
                    (0..g.len()).map(|i| if k < 3 { g.position[i][k] } else { g.normal[i][k - 3] }).collect();
                AnyChannel::new(*n, FlatSamples::F32(v))
            })
            .collect();
        list.push(AnyChannel::new("M", FlatSamples::F32(m)));
        let image = Image::from_channels((9, 30), AnyChannels::sort(SmallVec::from_vec(list)));
        let mut out = Cursor::new(Vec::new());
        image.write().to_buffered(&mut out).unwrap();
        let path = file("bad-m-band.exr", &out.into_inner());
        let f = GBufferFile::open(&path).unwrap();
        assert!(f.read_rows(0, 20).is_ok(), "the pixel is not in rows 0 to 19");
        let e = f.read_rows(16, 8).unwrap_err().to_string();
        assert!(e.contains("bad-m-band.exr: M: pixel (3, 20) has fractional material index 2.5"), "{e}");
        assert_eq!(read_gbuffer(&path).unwrap_err().to_string(), e);
    }

    /// The byte offset of the offset table of a single-part file: just past its header.
    fn offsets_at(bytes: &[u8]) -> usize {
        let mut at = 8;
        while bytes[at] != 0 {
            let name_end = at + bytes[at..].iter().position(|&b| b == 0).unwrap();
            let type_end = name_end + 1 + bytes[name_end + 1..].iter().position(|&b| b == 0).unwrap();
            let size = u32::from_le_bytes(bytes[type_end + 1..type_end + 5].try_into().unwrap()) as usize;
            at = type_end + 5 + size;
        }
        at + 1
    }

    #[test]
    fn a_chunk_declaring_another_row_is_refused() {
        // exr would place the chunk of slot 6 at row 2: a whole-file read and a band of rows 4 to 7
        // would disagree about rows 2 and 6.
        let mut g = varied(8, 8);
        g.normal.fill([0.0, 0.0, 1.0]);
        let plain: &[(&str, &str)] =
            &[("P.X", "P.X"), ("P.Y", "P.Y"), ("P.Z", "P.Z"), ("N.X", "N.X"), ("N.Y", "N.Y"), ("N.Z", "N.Z")];
        let lines = Encoding {
            compression: Compression::Uncompressed,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let mut bytes = encode_parts(&g, lines, &[("", plain)]);
        assert!(read_gbuffer(&file("rows-valid.exr", &bytes)).is_ok());
        let slot6 = offsets_at(&bytes) + 6 * 8;
        let chunk = u64::from_le_bytes(bytes[slot6..slot6 + 8].try_into().unwrap()) as usize;
        assert_eq!(&bytes[chunk..chunk + 4], &6i32.to_le_bytes(), "the chunk of row 6");
        bytes[chunk..chunk + 4].copy_from_slice(&2i32.to_le_bytes());
        let path = file("row-moved.exr", &bytes);
        for e in [read_gbuffer(&path).unwrap_err(), GBufferFile::open(&path).unwrap_err()] {
            let e = e.to_string();
            assert!(e.contains("row-moved.exr: file: a chunk of layer 0 in slot 6"), "{e}");
            assert!(e.contains("declares row 2, but the slot is row 6"), "{e}");
        }
    }

    #[test]
    fn bands_read_the_file_that_was_opened() {
        // A renderer renames its next frame over the path while the last one is being shaded: every
        // band still comes from the file `open` checked, whose channels may not even match the new one.
        let dir = std::env::temp_dir().join(format!("vkphong-exr-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("frame.exr");
        let first = varied(12, 10);
        write_gbuffer(&path, &first).unwrap();
        let f = GBufferFile::open(&path).unwrap();
        assert_eq!(f.read_rows(0, 4).unwrap(), rows_of(&first, 0, 4));
        let mut next = GBuffer::new(12, 10).unwrap();
        next.normal.fill([1.0, 0.0, 0.0]);
        let half = Encoding {
            compression: Compression::ZIP1,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let f16_file = {
            let n = next.len();
            let list = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z"]
                .iter()
                .enumerate()
                .map(|(k, name)| {
                    let v = (0..n)
                        .map(|i| f16::from_f32(if k < 3 { 0.0 } else { next.normal[i][k - 3] }))
                        .collect();
                    AnyChannel::new(*name, FlatSamples::F16(v))
                })
                .collect();
            let channels = AnyChannels::sort(SmallVec::from_vec(list));
            let image = Image::from_layer(Layer::new((12, 10), LayerAttributes::default(), half, channels));
            let mut out = Cursor::new(Vec::new());
            image.write().to_buffered(&mut out).unwrap();
            out.into_inner()
        };
        let tmp = dir.join("frame.exr.next");
        std::fs::write(&tmp, f16_file).unwrap();
        std::fs::rename(&tmp, &path).unwrap();
        assert_eq!(f.read_rows(4, 6).unwrap(), rows_of(&first, 4, 6), "the opened file, not the new one");
        assert_eq!(
            read_gbuffer(&path).unwrap().normal[0],
            [1.0, 0.0, 0.0],
            "the path now names the next frame"
        );
    }

    #[test]
    fn a_chunk_too_large_to_hold_per_band_is_refused() {
        // One ZIP tile as large as a 32768 x 32768 image, in a file padded to the size its header could
        // compress into: a band read would decode (and hold) the whole 7-channel tile for every band.
        let side = 32768usize;
        let mut bytes = one_tile_declaring(side, Compression::ZIP1, 0);
        let declared = (side * side * 7 * 4) as u64;
        bytes.resize((declared / 2048 + 1) as usize, 0);
        let path = file("one-huge-tile.exr", &bytes);
        let e = GBufferFile::open(&path).unwrap_err().to_string();
        assert!(e.contains("one-huge-tile.exr: one chunk's pixel data, in bytes,"), "{e}");
        assert!(e.contains(&format!("is {declared}, above the limit of {MAX_CHUNK_BYTES}")), "{e}");
        let e = read_gbuffer(&path).unwrap_err().to_string();
        assert!(e.contains("above the limit of 67108864"), "in memory, the pixel limit: {e}");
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
