//! glTF 2.0 scene loading: triangle meshes, materials, KHR_lights_punctual lights and cameras, mapped
//! onto the Phong model.
//!
//! [`load`] reads `.gltf` (JSON with embedded base64 `data:` buffers or external buffer files next to
//! it) and `.glb` (binary glTF). The container, the buffers and every accessor are read and
//! bounds-checked here rather than by the `gltf` crate's importer, so malformed, truncated or hostile
//! files give an [`Error::Input`] naming the file and the offending glTF field, never a panic, and sizes
//! are checked against [`MAX_VERTICES`] and [`MAX_TRIANGLES`] before anything is allocated. The `gltf`
//! crate parses and validates the JSON document, except that POSITION accessors need not declare
//! `min` and `max` (the accessors are bounds-checked here instead), that an accessor may have neither
//! a bufferView nor sparse values (it reads as zeros, as glTF says), and that `KHR_materials_specular`
//! may be in `extensionsRequired` (the crate reads it but leaves it out of its list). Decoding errors
//! name the field path the decoder stopped at.
//!
//! **Scene and hierarchy.** The default scene (`scene`), else scene 0, else (a file without scenes)
//! every root node, is walked depth first, children in order. A node's world matrix is its parent's
//! times its own (`matrix`, or translation x rotation x scale), in f64. A node reached twice (a cycle,
//! or a node with two parents) is an error.
//!
//! **Meshes.** Every triangle primitive of every mesh instance is placed in world space and merged into
//! one [`Mesh`]: positions by the world matrix, normals by its inverse transpose (computed as the
//! cofactor matrix, so a singular scale still gives the flattened surface's normal) and then
//! normalised. Where the world matrix mirrors (negative determinant) the triangles' winding is swapped,
//! as glTF prescribes, so front faces stay counter-clockwise. `TRIANGLES`, `TRIANGLE_STRIP` and
//! `TRIANGLE_FAN`, indexed or not, are supported (strips and fans become lists; a `TRIANGLES` count
//! that is not a multiple of 3 leaves its last one or two vertices out, as drivers do and as the glTF
//! Validator warns, counted in [`GltfScene::incomplete_triangles`]); points and lines, and a
//! primitive with fewer than 3 vertices, are errors. Only `POSITION`, `NORMAL` and `indices` are read:
//! texture coordinates, tangents, colours, skins and morph targets are ignored.
//!
//! **Normals.** The file's `NORMAL` is used when present; a primitive without it gets
//! [`mesh::vertex_normals`] of its own positions and triangles, in model space before the transform,
//! and is counted in [`GltfScene::generated_normals`]. Individual zero or non-finite normals in a file
//! are replaced by the generated normal of that vertex.
//!
//! **Materials.** pbrMetallicRoughness becomes Phong, component-wise, with baseColorFactor's RGB
//! (alpha is ignored), metallic and roughness in glTF's [0, 1] (values outside are errors that name
//! the field; rounding up to 1e-6 past it is clamped), and roughness raised to at least 0.01:
//! - kd = baseColor x (1 - metallic);
//! - F0 = 0.04 x specularFactor x specularColorFactor from KHR_materials_specular (F0 = 0.04 without
//!   it), each component at most 1;
//! - ks = F0 x (1 - metallic) + baseColor x metallic;
//! - shininess = clamp(2 / r^4 - 2, 0, 10000) with r = max(roughness, 0.01), the Beckmann-to-Phong
//!   correspondence (a GGX/Beckmann lobe of roughness r is close to a Phong lobe of that exponent);
//! - ka = kd x [`ImportOptions::ambient_factor`].
//!
//! Textures (base colour, metallic-roughness, normal, occlusion, emissive) are ignored, as are
//! emission and alpha; `doubleSided` is kept per material ([`GltfScene::double_sided`]). The material
//! table holds one entry per glTF material, in glTF order, named after it, plus, only where a primitive
//! has no material, one default material appended last:
//! [`Material::default`]'s kd, ks and shininess with ka = kd x ambient factor (glTF's own default
//! material is a rough white metal, which has no diffuse term in Phong).
//!
//! **Lights.** Every node with a KHR_lights_punctual light places one instance in world space. Point
//! and spot lights sit at the node's world origin and get [`Attenuation::INVERSE_SQUARE`], glTF's
//! physical falloff. A directional light shines along the node's world -Z axis, and so does a spot;
//! a spot's cone angles come from the file (glTF's defaults are 0 and pi/4). They must satisfy glTF's
//! 0 <= inner < outer <= pi/2 (to within 1e-6, the rounding of an exporter; anything else is an error
//! naming the angle), and the inner one is then kept at most outer - 1e-4. Diffuse and specular
//! intensity are both color x intensity x [`GltfScene::light_scale`]. The `range` property becomes the light's range
//! cutoff: beyond it the light contributes nothing (glTF lets implementations choose how a light fades
//! before its range; vkphong keeps the inverse-square falloff up to it and cuts there).
//!
//! **Units and exposure.** glTF (and Blender's exporter) give point and spot intensities in candela
//! and directional ones in lux, so a Blender lamp arrives with an intensity in the thousands; on a
//! Phong scale, where a light of intensity 1 fully lights a white surface, it needs scaling.
//! [`ImportOptions::exposure`] sets the scale; left `None` it is automatic: the scale that brings the
//! brightest light's unscaled contribution at the scene to 1, that contribution being
//! intensity x max(color) / d^2 for a point or spot light at distance d from the centre of the mesh
//! bounds (d at least 1e-3 x the bounds' diagonal) and intensity x max(color) for a directional light.
//! Without lights the scale is 1.
//!
//! **Cameras.** Every node with a camera gives a [`Camera`] whose `view_to_world` is the node's world
//! matrix with any scale removed (a rigid transform; the camera looks along its local -Z with +Y up),
//! with the perspective or orthographic projection from the file. A camera the file describes badly
//! (a degenerate transform, a field of view outside (0, pi), zfar <= znear, a zero magnification) does
//! not stop the file from loading: it stays in its place as an [`InvalidCamera`], and only choosing it
//! ([`GltfScene::camera`]) is an error naming the file and field.

use std::borrow::Cow;
use std::collections::hash_map::{Entry, HashMap};
use std::path::Path;

use ::gltf::accessor::{DataType, Dimensions};
use ::gltf::json::validation::{Error as ValidationError, Validate as _};
use ::gltf::mesh::{Mode, Semantic};
use ::gltf::scene::Transform;
use ::gltf::Document;
use glam::{DMat3, DMat4, DQuat, DVec3};

use crate::error::{Error, Result};
use crate::mesh::{self, Mesh, Vertex};
use crate::model::{
    Attenuation, DirectionalLight, Light, Material, PointLight, Space, SpotLight, COORD_LIMIT, MAX_LIGHTS,
};

/// Most vertices a loaded scene may hold, summed over all mesh instances: 2^24 (16 Mi).
pub const MAX_VERTICES: usize = 1 << 24;

/// Most triangles a loaded scene may hold, summed over all mesh instances: 2^24 (16 Mi).
pub const MAX_TRIANGLES: usize = 1 << 24;

/// Largest `.gltf`/`.glb` file, and largest external buffer file, that [`load`] reads: 2 GiB.
pub const MAX_FILE_BYTES: u64 = 1 << 31;

/// Smallest gap between a spot light's inner and outer cone angles, in radians.
const MIN_CONE_GAP: f64 = 1e-4;
/// How far a cone angle may lie outside glTF's range and still be clamped into it, in radians: the
/// rounding of pi/2 or 0 by an exporter, not a different cone.
const CONE_SLOP: f64 = 1e-6;

/// How [`load`] maps glTF onto the Phong model.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportOptions {
    /// Factor applied to every light intensity; `None` chooses it automatically (see the module docs).
    pub exposure: Option<f64>,
    /// Ambient reflectance as a fraction of the diffuse one: ka = kd x this. Default 0.2.
    pub ambient_factor: f64,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions { exposure: None, ambient_factor: 0.2 }
    }
}

/// A camera's projection, as glTF defines it (angles in radians).
#[derive(Clone, Debug, PartialEq)]
pub enum Projection {
    /// Perspective projection.
    Perspective {
        /// Vertical field of view.
        yfov: f64,
        /// Width over height, if the file fixes it.
        aspect: Option<f64>,
        /// Near plane distance.
        znear: f64,
        /// Far plane distance; `None` is an infinite projection.
        zfar: Option<f64>,
    },
    /// Orthographic projection.
    Orthographic {
        /// Half the horizontal extent.
        xmag: f64,
        /// Half the vertical extent.
        ymag: f64,
        /// Near plane distance.
        znear: f64,
        /// Far plane distance.
        zfar: f64,
    },
}

/// A camera placed in the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// The glTF camera's name, else its node's.
    pub name: Option<String>,
    /// Camera-to-world rigid transform; the camera looks along its local -Z with +Y up (glTF's
    /// convention).
    pub view_to_world: DMat4,
    /// The projection.
    pub projection: Projection,
}

/// A camera the file describes badly: a degenerate node transform, or a projection that images nothing.
/// Loading keeps it in its place among [`GltfScene::cameras`], so a file whose other cameras are good
/// still loads; the error is raised only where this camera is chosen ([`GltfScene::camera`]).
#[derive(Clone, Debug, PartialEq)]
pub struct InvalidCamera {
    /// The file.
    pub file: String,
    /// The offending field, for example `cameras[1].perspective.yfov` or `nodes[4]`.
    pub field: String,
    /// What is wrong.
    pub message: String,
    /// The index of the node that places the camera.
    pub node: usize,
}

impl InvalidCamera {
    /// The error that choosing this camera gives ([`Error::Input`]).
    pub fn to_error(&self) -> Error {
        Error::input(&self.file, &self.field, &self.message)
    }
}

/// What [`load`] returns: the scene's geometry, materials, lights and cameras in world space.
#[derive(Clone, Debug)]
pub struct GltfScene {
    /// Every triangle primitive of the scene, transformed to world space and merged.
    pub mesh: Mesh,
    /// One material per glTF material in glTF order, then, only if some primitive has no material, the
    /// default material. Vertex material indices index this table.
    pub materials: Vec<Material>,
    /// The KHR_lights_punctual light instances in world space, scaled by `light_scale`.
    pub lights: Vec<Light>,
    /// Every camera node instance, in node traversal order; a badly described one is kept as the
    /// reason it cannot be used.
    pub cameras: Vec<Result<Camera, InvalidCamera>>,
    /// Per material (as `materials`): glTF's `doubleSided` (default false: back faces are culled).
    pub double_sided: Vec<bool>,
    /// How many cameras the file's `cameras` array defines (a camera is in [`GltfScene::cameras`] once
    /// for every node of the scene that places it).
    pub file_cameras: usize,
    /// How many `TRIANGLES` primitives had a vertex (or index) count that is not a multiple of 3: their
    /// last one or two vertices were left out.
    pub incomplete_triangles: usize,
    /// How many primitives had no `NORMAL` attribute and got generated normals.
    pub generated_normals: usize,
    /// The exposure applied to every light intensity.
    pub light_scale: f64,
}

impl GltfScene {
    /// Camera `index` (in [`GltfScene::cameras`] order), or the error naming what is wrong with it: a
    /// camera the file describes badly ([`InvalidCamera`], naming the file and field), or an index past
    /// the list ([`Error::Usage`]; the scene does not keep its file name, so add it yourself).
    pub fn camera(&self, index: usize) -> Result<&Camera> {
        match self.cameras.get(index) {
            Some(Ok(c)) => Ok(c),
            Some(Err(bad)) => Err(bad.to_error()),
            None => Err(Error::Usage(format!(
                "camera {index} does not exist: the scene places {} camera(s)",
                self.cameras.len()
            ))),
        }
    }
}

/// Loads a `.gltf` or `.glb` file.
///
/// Errors name the file and the glTF field at fault: [`Error::Io`] when the file cannot be read,
/// [`Error::Input`] for malformed, truncated or unsupported content (a missing external buffer names its
/// URI, an unsupported primitive its mesh and primitive), [`Error::Limit`] when the scene is larger
/// than [`MAX_VERTICES`], [`MAX_TRIANGLES`], [`MAX_LIGHTS`] or the file larger than [`MAX_FILE_BYTES`].
pub fn load(path: &Path, options: &ImportOptions) -> Result<GltfScene> {
    let bytes = super::read_limited(path, MAX_FILE_BYTES)?;
    parse(path, &bytes, options)
}

/// The external files a glTF file refers to (buffers and images given by relative URIs), resolved
/// against its folder: inputs too, so a command refuses to write over them. Best effort: a file that
/// cannot be read or parsed lists none ([`load`] reports what is wrong with it).
pub fn external_files(path: &Path) -> Vec<std::path::PathBuf> {
    // Only a regular file can be read twice: a pipe is read once, by `load`.
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return Vec::new();
    }
    let Some(bytes) = document_json(path) else { return Vec::new() };
    let json = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
    let Ok(root) = ::gltf::json::deserialize::from_slice::<::gltf::json::Root>(json) else {
        return Vec::new();
    };
    let uris = root.buffers.iter().filter_map(|b| b.uri.as_deref());
    let uris = uris.chain(root.images.iter().filter_map(|i| i.uri.as_deref()));
    let dir = path.parent().unwrap_or(Path::new("."));
    uris.filter(|u| !u.starts_with("data:") && !has_scheme(u))
        .filter_map(percent_decode)
        .filter(|d| !Path::new(d).is_absolute())
        .map(|d| dir.join(d))
        .collect()
}

/// The JSON document of a glTF file: the whole of a `.gltf`, only the JSON chunk of a `.glb` (its binary
/// chunk, possibly most of the file, is not read). `None` where it cannot be read.
fn document_json(path: &Path) -> Option<Vec<u8>> {
    use std::io::Read as _;
    let mut f = std::fs::File::open(path).ok()?;
    let mut head = [0u8; 20];
    let mut got = 0;
    while got < head.len() {
        match f.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(_) => return None,
        }
    }
    if got == head.len() && head.starts_with(b"glTF") && &head[16..20] == b"JSON" {
        let len = u32::from_le_bytes([head[12], head[13], head[14], head[15]]) as u64;
        let mut json = Vec::new();
        f.take(len.min(MAX_FILE_BYTES)).read_to_end(&mut json).ok()?;
        return Some(json);
    }
    super::read_limited(path, MAX_FILE_BYTES).ok()
}

/// [`load`] on the file's bytes; `path` names the file and locates external buffers.
fn parse(path: &Path, bytes: &[u8], options: &ImportOptions) -> Result<GltfScene> {
    if let Some(e) = options.exposure {
        if !e.is_finite() || e < 0.0 {
            return Err(Error::Usage(format!("ImportOptions::exposure must be finite and >= 0, got {e}")));
        }
    }
    if !options.ambient_factor.is_finite() || options.ambient_factor < 0.0 {
        return Err(Error::Usage(format!(
            "ImportOptions::ambient_factor must be finite and >= 0, got {}",
            options.ambient_factor
        )));
    }
    let file = path.display().to_string();
    let binary = bytes.starts_with(b"glTF");
    let (json, blob) = if binary { split_glb(&file, bytes)? } else { (bytes, None) };
    let json = json.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(json);
    let root: ::gltf::json::Root = ::gltf::json::deserialize::from_slice(json).map_err(|e| {
        use serde_json::error::Category;
        if matches!(e.classify(), Category::Data | Category::Syntax) && e.line() > 0 {
            // Name the field the decoder stopped at, as the file spells it.
            let text = e.to_string();
            let message = text.rfind(" at line ").map_or(text.as_str(), |cut| &text[..cut]);
            let missing = message.strip_prefix("missing field `").and_then(|m| m.strip_suffix('`'));
            if let Some(mut field) = json_path_at(json, e.line(), e.column(), missing.is_some()) {
                // A wrong array length is reported at its end: the path is the array's.
                if message.starts_with("invalid length") || message == "trailing characters" {
                    if let Some(cut) = field.rfind('[').filter(|_| field.ends_with(']')) {
                        field.truncate(cut);
                    }
                }
                let message = if message == "trailing characters" {
                    "too many elements for this field"
                } else {
                    message
                };
                if let Some(name) = missing {
                    field = if field.is_empty() { name.to_string() } else { format!("{field}.{name}") };
                }
                if !field.is_empty() {
                    return Error::input(
                        &file,
                        field,
                        format!("{message} (line {}, column {})", e.line(), e.column()),
                    );
                }
            }
        }
        let msg = if binary {
            format!("the JSON chunk is not valid glTF JSON: {e}")
        } else if e.is_eof() {
            format!("truncated glTF JSON: {e}")
        } else if json.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{') {
            format!("not valid glTF JSON: {e}")
        } else {
            format!("not a glTF 2.0 file: neither binary glTF (no `glTF` magic) nor JSON ({e})")
        };
        Error::input(&file, "file", msg)
    })?;
    if !root.asset.version.starts_with("2.") {
        return Err(Error::input(
            &file,
            "asset.version",
            format!("glTF version {} is not supported (2.x only)", root.asset.version),
        ));
    }
    // gltf-json's validation indexes the accessors with each POSITION attribute unchecked: check first.
    let positions_key = ::gltf::json::validation::Checked::Valid(Semantic::Positions);
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(index) = prim.attributes.get(&positions_key) {
                if index.value() >= root.accessors.len() {
                    return Err(Error::input(
                        &file,
                        format!("meshes[{m}].primitives[{p}].attributes.POSITION"),
                        format!(
                            "accessor {} does not exist ({} accessors)",
                            index.value(),
                            root.accessors.len()
                        ),
                    ));
                }
            }
        }
    }
    // The gltf crate's validation, minus the rule that POSITION accessors declare min and max: the
    // accessors are bounds-checked here, so files from exporters that omit them still load.
    let mut problems = Vec::new();
    root.validate(&root, ::gltf::json::Path::new, &mut |path, error| {
        let path = path();
        let min_max = path.as_str().ends_with(".min") || path.as_str().ends_with(".max");
        // glTF 2.0 lets an accessor have neither a bufferView nor sparse values: it reads as zeros
        // (gltf-json asks for one of them; read_accessor zero-fills).
        let zeros = error == ValidationError::Missing
            && path.as_str().starts_with("accessors[")
            && path.as_str().ends_with("].bufferView");
        // gltf-json 1.4 reads KHR_materials_specular but leaves it out of the extensions it accepts
        // as required: vkphong supports it, so a file that requires it loads.
        // (The path reads `extensionsRequired[i] = "name"`.)
        let specular_required = error == ValidationError::Unsupported
            && path.as_str().starts_with("extensionsRequired[")
            && path.as_str().ends_with("= \"KHR_materials_specular\"");
        if !(specular_required || zeros || min_max && error == ValidationError::Missing) {
            problems.push((path, error));
        }
    });
    if !problems.is_empty() {
        return Err(validation_error(&file, &problems));
    }
    let doc = Document::from_json_without_validation(root);
    let buffers = load_buffers(path, &file, &doc, blob)?;
    Loader { file, doc: &doc, buffers }.scene(options)
}

/// The path (`cameras[0].perspective.yfov`) of the JSON value being read at `line` and `column` (as
/// serde_json reports an error: 1-based, the column in bytes, just past the offending byte) of `text`,
/// or `None` if the position is not in it. An object's path while its keys are read, or with
/// `object_only` (a missing field is reported at its object's end); a value's, with its key, once the
/// key is read.
fn json_path_at(text: &[u8], line: usize, column: usize, object_only: bool) -> Option<String> {
    enum Frame {
        Object(Option<String>),
        Array(usize),
    }
    // The byte offset of the position.
    let mut offset = None;
    let (mut l, mut line_start) = (1, 0);
    for (i, &b) in text.iter().enumerate() {
        if l == line {
            break;
        }
        if b == b'\n' {
            l += 1;
            line_start = i + 1;
        }
    }
    if l == line {
        offset = Some((line_start + column.saturating_sub(1)).min(text.len()));
    }
    let end = offset?;
    let mut stack: Vec<Frame> = Vec::new();
    let mut expecting_key = false;
    let mut i = 0;
    while i < end {
        match text[i] {
            b'"' => {
                // Only a key's bytes are kept (a value may be a megabytes-long data URI); the
                // one-letter escapes are decoded, a \u escape is kept as written.
                let mut key = Vec::new();
                i += 1;
                while i < text.len() && text[i] != b'"' {
                    let mut c = text[i];
                    if c == b'\\' {
                        i += 1;
                        c = match text.get(i) {
                            Some(b'n') => b'\n',
                            Some(b't') => b'\t',
                            Some(b'r') => b'\r',
                            Some(b'b') => 8,
                            Some(b'f') => 12,
                            Some(b'u') => {
                                if expecting_key {
                                    key.push(b'\\');
                                }
                                b'u'
                            }
                            Some(&other) => other,
                            None => break,
                        };
                    }
                    if expecting_key {
                        key.push(c);
                    }
                    i += 1;
                }
                if expecting_key {
                    if let Some(Frame::Object(k)) = stack.last_mut() {
                        *k = Some(String::from_utf8_lossy(&key).into_owned());
                    }
                    expecting_key = false;
                }
            }
            b'{' => {
                stack.push(Frame::Object(None));
                expecting_key = true;
            }
            b'[' => {
                stack.push(Frame::Array(0));
                expecting_key = false;
            }
            b'}' | b']' => {
                stack.pop();
                expecting_key = false;
            }
            b',' => match stack.last_mut() {
                Some(Frame::Array(n)) => *n += 1,
                Some(Frame::Object(_)) => expecting_key = true,
                None => {}
            },
            _ => {}
        }
        i += 1;
    }
    let mut path = String::new();
    for frame in &stack {
        match frame {
            Frame::Object(Some(k)) => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
            }
            Frame::Object(None) => {}
            Frame::Array(n) => path.push_str(&format!("[{n}]")),
        }
    }
    // A key read but its object's value not yet begun (`{"a": ` then the error) still names it; an
    // object whose keys are being read when a key is expected names the object.
    if expecting_key || object_only {
        if let Some(Frame::Object(Some(k))) = stack.last() {
            path.truncate(path.len() - k.len());
            if path.ends_with('.') {
                path.pop();
            }
        }
    }
    Some(path)
}

/// Splits a binary glTF container into its JSON chunk and optional BIN chunk, checking every length.
fn split_glb<'a>(file: &str, bytes: &'a [u8]) -> Result<(&'a [u8], Option<&'a [u8]>)> {
    let truncated = |what: String| Error::input(file, "file", format!("truncated binary glTF: {what}"));
    let u32_at =
        |b: &[u8], at: usize| b.get(at..at + 4).and_then(|s| s.try_into().ok()).map(u32::from_le_bytes);
    let (Some(version), Some(length)) = (u32_at(bytes, 4), u32_at(bytes, 8)) else {
        return Err(truncated(format!("the 12-byte header is cut off at {} bytes", bytes.len())));
    };
    if version != 2 {
        return Err(Error::input(
            file,
            "file",
            format!("binary glTF version {version} is not supported (2 only)"),
        ));
    }
    let length = length as usize;
    if length > bytes.len() {
        return Err(truncated(format!("the header says {length} bytes, the file has {}", bytes.len())));
    }
    if length < 12 {
        return Err(Error::input(
            file,
            "file",
            format!("invalid binary glTF: the header's length {length} is shorter than the header"),
        ));
    }
    let body = &bytes[12..length];
    let (mut pos, mut index) = (0usize, 0usize);
    let (mut json, mut bin) = (None, None);
    while pos < body.len() {
        let (Some(chunk_len), Some(kind)) = (u32_at(body, pos), body.get(pos + 4..pos + 8)) else {
            return Err(truncated(format!("the header of chunk {index} is cut off")));
        };
        let start = pos + 8;
        let Some(data) = start.checked_add(chunk_len as usize).and_then(|end| body.get(start..end)) else {
            return Err(truncated(format!(
                "chunk {index} ({}) declares {chunk_len} bytes, only {} remain",
                String::from_utf8_lossy(kind).trim_end_matches('\0'),
                body.len() - start
            )));
        };
        match (index, kind) {
            (0, b"JSON") => json = Some(data),
            (0, _) => {
                return Err(Error::input(file, "file", "invalid binary glTF: the first chunk is not JSON"));
            }
            (_, b"BIN\0") if bin.is_none() => bin = Some(data),
            // Unknown chunks must be ignored (glTF 2.0, section 4.4.3).
            _ => {}
        }
        pos = start + data.len();
        index += 1;
    }
    let json = json.ok_or_else(|| truncated("there is no JSON chunk".into()))?;
    Ok((json, bin))
}

/// An input error naming the first of the document's validation problems.
fn validation_error(file: &str, problems: &[(::gltf::json::Path, ValidationError)]) -> Error {
    let more = match problems.len() {
        0 | 1 => String::new(),
        n => format!(" (and {} more problems)", n - 1),
    };
    match problems.first() {
        Some((path, error)) => {
            let hint = match error {
                ValidationError::Unsupported => {
                    " (vkphong supports KHR_lights_punctual and KHR_materials_specular)"
                }
                _ => "",
            };
            let field = gltf_spelling(&path.to_string());
            let hint = if field.ends_with(".type") && field.contains("KHR_lights_punctual.lights[") {
                " (a light's type is \"point\", \"directional\" or \"spot\")"
            } else {
                hint
            };
            Error::input(file, &field, format!("{}{hint}{more}", error.to_string().to_lowercase()))
        }
        None => Error::input(file, "file", "the glTF document is invalid"),
    }
}

/// A validation path as the file spells it: the gltf crate names extensions in camel case
/// (`khrLightsPunctual`), the file as `KHR_lights_punctual`.
fn gltf_spelling(path: &str) -> String {
    path.split('.')
        .map(|seg| match seg.strip_prefix("khr") {
            Some(rest) if rest.starts_with(|c: char| c.is_ascii_uppercase()) => {
                let mut out = String::from("KHR");
                for c in rest.chars() {
                    if c.is_ascii_uppercase() {
                        out.push('_');
                        out.push(c.to_ascii_lowercase());
                    } else {
                        out.push(c);
                    }
                }
                out
            }
            _ => seg.to_string(),
        })
        .collect::<Vec<_>>()
        .join(".")
}

/// Reads every buffer's bytes: the GLB binary chunk, base64 `data:` URIs or files relative to `path`.
fn load_buffers<'a>(
    path: &Path,
    file: &str,
    doc: &Document,
    blob: Option<&'a [u8]>,
) -> Result<Vec<Cow<'a, [u8]>>> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        let field = format!("buffers[{}]", buffer.index());
        let data: Cow<'a, [u8]> = match buffer.source() {
            ::gltf::buffer::Source::Bin => Cow::Borrowed(blob.ok_or_else(|| {
                Error::input(
                    file,
                    &field,
                    "refers to the binary chunk, but the file has none (is it a .glb?)",
                )
            })?),
            ::gltf::buffer::Source::Uri(uri) => {
                Cow::Owned(read_uri(path, file, &format!("{field}.uri"), uri)?)
            }
        };
        if data.len() < buffer.length() {
            return Err(Error::input(
                file,
                format!("{field}.byteLength"),
                format!(
                    "is {} but the buffer holds only {} bytes (truncated data?)",
                    buffer.length(),
                    data.len()
                ),
            ));
        }
        out.push(data);
    }
    Ok(out)
}

/// The bytes behind one buffer URI.
fn read_uri(path: &Path, file: &str, field: &str, uri: &str) -> Result<Vec<u8>> {
    if let Some(rest) = uri.strip_prefix("data:") {
        let Some((meta, payload)) = rest.split_once(',') else {
            return Err(Error::input(file, field, "a data: URI without a `,` before its payload"));
        };
        if !meta.ends_with(";base64") {
            return Err(Error::input(file, field, "only base64 data: URIs are supported"));
        }
        return base64_decode(payload)
            .map_err(|m| Error::input(file, field, format!("invalid base64 in the data: URI: {m}")));
    }
    if has_scheme(uri) {
        return Err(Error::input(
            file,
            field,
            format!("the URI `{uri}` has an unsupported scheme (relative paths and base64 data: URIs only)"),
        ));
    }
    let decoded = percent_decode(uri).ok_or_else(|| {
        Error::input(file, field, format!("`{uri}` is not a valid percent-encoded UTF-8 path"))
    })?;
    let relative = Path::new(&decoded);
    if relative.is_absolute() {
        return Err(Error::input(
            file,
            field,
            format!("`{uri}` is an absolute path; glTF URIs are relative"),
        ));
    }
    let full = path.parent().unwrap_or(Path::new(".")).join(relative);
    let cannot = |e: std::io::Error| {
        Error::input(file, field, format!("cannot read the buffer file `{uri}` ({}): {e}", full.display()))
    };
    let too_large = |len: u64| Error::Limit {
        what: format!("{file}: {field}: the size of `{uri}`"),
        value: len,
        limit: MAX_FILE_BYTES,
        hint: String::new(),
    };
    // Only regular files: a device such as /dev/zero never ends, and opening a FIFO blocks.
    let meta = std::fs::metadata(&full).map_err(cannot)?;
    if !meta.is_file() {
        return Err(Error::input(
            file,
            field,
            format!("the buffer `{uri}` ({}) is not a regular file", full.display()),
        ));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(too_large(meta.len()));
    }
    // A file that grows, or reports a size of 0 and streams on (as some under /proc do), stops at the limit.
    let mut bytes = Vec::new();
    std::fs::File::open(&full)
        .and_then(|f| std::io::Read::read_to_end(&mut std::io::Read::take(f, MAX_FILE_BYTES + 1), &mut bytes))
        .map_err(cannot)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// True when `uri` starts with an RFC 3986 scheme (`letter *(letter / digit / + / - / .)` then `:`).
fn has_scheme(uri: &str) -> bool {
    match uri.split_once(':') {
        Some((scheme, _)) => {
            let mut chars = scheme.chars();
            chars.next().is_some_and(|c| c.is_ascii_alphabetic())
                && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
        }
        None => false,
    }
}

/// Decodes `%XX` escapes; `None` for a malformed escape or a result that is not UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = b.get(i + 1..i + 3)?;
            if !hex.iter().all(u8::is_ascii_hexdigit) {
                return None;
            }
            out.push(u8::from_str_radix(std::str::from_utf8(hex).ok()?, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// Decodes standard (or URL-safe) base64, with or without `=` padding.
fn base64_decode(s: &str) -> std::result::Result<Vec<u8>, String> {
    let body = s.trim_end_matches('=');
    if s.len() - body.len() > 2 {
        return Err("too much `=` padding".into());
    }
    if body.len() % 4 == 1 {
        return Err(format!("{} characters is not a valid base64 length", body.len()));
    }
    let mut out = Vec::with_capacity(body.len() / 4 * 3 + 2);
    let (mut acc, mut bits) = (0u32, 0u32);
    for (i, c) in body.bytes().enumerate() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' | b'-' => 62,
            b'/' | b'_' => 63,
            _ => return Err(format!("unexpected character {:?} at offset {i}", c as char)),
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

fn le<const N: usize>(b: &[u8]) -> [u8; N] {
    b.get(..N).and_then(|s| s.try_into().ok()).unwrap_or([0; N])
}

/// One component of an attribute as f32, with glTF's normalisation for integer types.
fn component(b: &[u8], ty: DataType, normalized: bool) -> f32 {
    let (v, scale) = match ty {
        DataType::F32 => return f32::from_le_bytes(le(b)),
        DataType::I8 => (i8::from_le_bytes(le(b)) as f32, 127.0),
        DataType::U8 => (u8::from_le_bytes(le(b)) as f32, 255.0),
        DataType::I16 => (i16::from_le_bytes(le(b)) as f32, 32767.0),
        DataType::U16 => (u16::from_le_bytes(le(b)) as f32, 65535.0),
        DataType::U32 => (u32::from_le_bytes(le(b)) as f32, 4294967295.0),
    };
    if normalized {
        (v / scale).max(-1.0)
    } else {
        v
    }
}

/// The triangle list (three indices each) of a primitive's vertex sequence.
fn triangle_list(mode: Mode, seq: &[u32]) -> Vec<u32> {
    match mode {
        Mode::Triangles => seq[..seq.len() / 3 * 3].to_vec(),
        // glTF 2.0, section 3.7.2.1: p_i = {v_i, v_(i + 1 + i % 2), v_(i + 2 - i % 2)}.
        Mode::TriangleStrip => seq
            .windows(3)
            .enumerate()
            .flat_map(|(i, w)| if i % 2 == 0 { [w[0], w[1], w[2]] } else { [w[0], w[2], w[1]] })
            .collect(),
        // p_i = {v_(i + 1), v_(i + 2), v_0}.
        Mode::TriangleFan => match seq.split_first() {
            Some((&first, rest)) => rest.windows(2).flat_map(|w| [w[0], w[1], first]).collect(),
            None => Vec::new(),
        },
        _ => Vec::new(),
    }
}

/// A primitive decoded in model space.
struct Primitive {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    triangles: Vec<u32>,
    material: u32,
}

/// A mesh placed by a node.
struct Instance<'a> {
    mesh: ::gltf::Mesh<'a>,
    node: usize,
    world: DMat4,
}

struct Loader<'a> {
    file: String,
    doc: &'a Document,
    buffers: Vec<Cow<'a, [u8]>>,
}

impl<'a> Loader<'a> {
    fn bad(&self, field: impl Into<String>, message: impl Into<String>) -> Error {
        Error::input(&self.file, field, message)
    }

    fn scene(&self, options: &ImportOptions) -> Result<GltfScene> {
        let mut instances = Vec::new();
        let mut light_nodes = Vec::new();
        let mut cameras = Vec::new();
        self.walk(|node, world| {
            if let Some(mesh) = node.mesh() {
                instances.push(Instance { mesh, node: node.index(), world });
            }
            if let Some(light) = node.light() {
                light_nodes.push((light, node.index(), world));
            }
            if let Some(camera) = node.camera() {
                cameras.push(self.camera(node, &camera, world));
            }
            Ok(())
        })?;
        if light_nodes.len() > MAX_LIGHTS {
            return Err(Error::Limit {
                what: format!("{}: the light count", self.file),
                value: light_nodes.len() as u64,
                limit: MAX_LIGHTS as u64,
                hint: String::new(),
            });
        }
        self.check_sizes(&instances)?;

        let mut materials = self.materials(options.ambient_factor)?;
        // glTF's default material, for primitives without one: appended only if one is drawn, so it
        // counts against the limits (and the baked tables) only then.
        let default_material = materials.len() as u32;
        let mut decoded: HashMap<usize, Vec<Primitive>> = HashMap::new();
        let mut generated_normals = 0;
        let mut incomplete_triangles = 0;
        let mut mesh = Mesh::default();
        for inst in &instances {
            if let Entry::Vacant(slot) = decoded.entry(inst.mesh.index()) {
                slot.insert(self.decode_mesh(
                    &inst.mesh,
                    default_material,
                    &mut generated_normals,
                    &mut incomplete_triangles,
                )?);
            }
            if let Some(prims) = decoded.get(&inst.mesh.index()) {
                self.place(prims, inst, &mut mesh)?;
            }
        }
        let mut double_sided: Vec<bool> = self.doc.materials().map(|m| m.double_sided()).collect();
        if materials.is_empty() || mesh.vertices.iter().any(|v| v.material == default_material) {
            let d = Material::default();
            materials.push(Material { name: None, ka: d.kd * options.ambient_factor, ..d });
            double_sided.push(false);
        }
        let (lights, light_scale) = self.lights(&light_nodes, &mesh, options.exposure)?;
        let file_cameras = self.doc.cameras().len();
        Ok(GltfScene {
            mesh,
            materials,
            lights,
            cameras,
            double_sided,
            file_cameras,
            incomplete_triangles,
            generated_normals,
            light_scale,
        })
    }

    /// Visits the scene's nodes depth first with their world matrices.
    fn walk(&self, mut visit: impl FnMut(&::gltf::Node<'a>, DMat4) -> Result<()>) -> Result<()> {
        let roots: Vec<::gltf::Node<'a>> = match self.doc.default_scene().or_else(|| self.doc.scenes().next())
        {
            Some(scene) => scene.nodes().collect(),
            None => {
                let mut is_child = vec![false; self.doc.as_json().nodes.len()];
                for n in self.doc.nodes() {
                    for c in n.children() {
                        if let Some(flag) = is_child.get_mut(c.index()) {
                            *flag = true;
                        }
                    }
                }
                self.doc.nodes().filter(|n| !is_child.get(n.index()).copied().unwrap_or(false)).collect()
            }
        };
        let mut visited = vec![false; self.doc.as_json().nodes.len()];
        let mut stack: Vec<(::gltf::Node<'a>, DMat4)> =
            roots.into_iter().rev().map(|n| (n, DMat4::IDENTITY)).collect();
        while let Some((node, parent)) = stack.pop() {
            let field = format!("nodes[{}]", node.index());
            match visited.get_mut(node.index()) {
                Some(seen) if !*seen => *seen = true,
                _ => {
                    return Err(self.bad(
                        field,
                        "the node is reached twice: the hierarchy has a cycle or a node with two parents",
                    ));
                }
            }
            let world = parent * self.local_matrix(&node)?;
            if !world.is_finite() {
                return Err(self.bad(field, "the world transform overflows (not finite)"));
            }
            visit(&node, world)?;
            let children: Vec<_> = node.children().collect();
            stack.extend(children.into_iter().rev().map(|c| (c, world)));
        }
        Ok(())
    }

    fn local_matrix(&self, node: &::gltf::Node) -> Result<DMat4> {
        let json = &self.doc.as_json().nodes[node.index()];
        if json.matrix.is_some()
            && (json.translation.is_some() || json.rotation.is_some() || json.scale.is_some())
        {
            return Err(self.bad(
                format!("nodes[{}].matrix", node.index()),
                "a node has a matrix or translation/rotation/scale, not both",
            ));
        }
        let m = match node.transform() {
            Transform::Matrix { matrix } => {
                // Column-major: the last row is the fourth component of every column.
                // (Within exporters' rounding of 1e-6, which is then dropped.)
                let last_row = matrix.map(|c| c[3]);
                let affine = [0.0, 0.0, 0.0, 1.0];
                if last_row.iter().zip(affine).any(|(&v, a)| (v - a).abs().is_nan() || (v - a).abs() > 1e-6) {
                    return Err(self.bad(
                        format!("nodes[{}].matrix", node.index()),
                        format!(
                            "is not an affine transform: its last row is {last_row:?}, must be [0, 0, 0, 1] (to within 1e-6)"
                        ),
                    ));
                }
                let mut m = DMat4::from_cols_array_2d(&matrix.map(|c| c.map(f64::from)));
                m.x_axis.w = 0.0;
                m.y_axis.w = 0.0;
                m.z_axis.w = 0.0;
                m.w_axis.w = 1.0;
                m
            }
            Transform::Decomposed { translation: t, rotation: r, scale: s } => {
                let q = DQuat::from_xyzw(r[0] as f64, r[1] as f64, r[2] as f64, r[3] as f64);
                let len = q.length();
                if !(len.is_finite() && len > 0.0) {
                    return Err(self.bad(
                        format!("nodes[{}].rotation", node.index()),
                        format!("{r:?} is not a rotation quaternion"),
                    ));
                }
                DMat4::from_scale_rotation_translation(
                    DVec3::from(s.map(f64::from)),
                    q / len,
                    DVec3::from(t.map(f64::from)),
                )
            }
        };
        if !m.is_finite() {
            return Err(self.bad(format!("nodes[{}]", node.index()), "the transform is not finite"));
        }
        Ok(m)
    }

    /// Checks modes and attributes of every instanced primitive, and the total sizes against the limits,
    /// before any accessor is read.
    fn check_sizes(&self, instances: &[Instance]) -> Result<()> {
        let (mut vertices, mut triangles) = (0u64, 0u64);
        for inst in instances {
            for prim in inst.mesh.primitives() {
                let field = format!("meshes[{}].primitives[{}]", inst.mesh.index(), prim.index());
                let mode = prim.mode();
                if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
                    return Err(self.bad(field, format!("mode {mode:?} is not supported (triangles only)")));
                }
                let positions = prim
                    .get(&Semantic::Positions)
                    .ok_or_else(|| self.bad(&field, "has no POSITION attribute"))?;
                let n = prim.indices().map_or(positions.count(), |a| a.count()) as u64;
                // A primitive needs 3 vertices (or indices) for one triangle. (glTF also wants a
                // multiple of 3 for TRIANGLES; a remainder is left out, as drivers do.)
                let what = if prim.indices().is_some() { "indices" } else { "attributes.POSITION" };
                if n < 3 {
                    return Err(self.bad(
                        format!("{field}.{what}"),
                        format!("mode {mode:?} needs at least 3 vertices, got a count of {n}"),
                    ));
                }
                vertices = vertices.saturating_add(positions.count() as u64);
                triangles = triangles.saturating_add(match mode {
                    Mode::Triangles => n / 3,
                    _ => n.saturating_sub(2),
                });
            }
        }
        for (what, value, limit) in
            [("vertex", vertices, MAX_VERTICES), ("triangle", triangles, MAX_TRIANGLES)]
        {
            if value > limit as u64 {
                return Err(Error::Limit {
                    what: format!("{}: the {what} count (all mesh instances together)", self.file),
                    value,
                    limit: limit as u64,
                    hint: "; split the scene or decimate its meshes".into(),
                });
            }
        }
        Ok(())
    }

    /// The bytes of a buffer view.
    fn view_bytes(&self, view: &::gltf::buffer::View, field: &str) -> Result<&[u8]> {
        let buffer = view.buffer().index();
        let data = self.buffers.get(buffer).ok_or_else(|| self.bad(field, "missing buffer"))?;
        let start = view.offset();
        start.checked_add(view.length()).and_then(|end| data.get(start..end)).ok_or_else(|| {
            self.bad(
                field,
                format!(
                    "bufferViews[{}] spans bytes {start}..{} but buffers[{buffer}] holds {} bytes",
                    view.index(),
                    start as u128 + view.length() as u128,
                    data.len()
                ),
            )
        })
    }

    /// Reads an accessor's elements (`elem` bytes each) through `decode`, sparse substitution included.
    fn read_accessor<T: Copy + Default>(
        &self,
        acc: &::gltf::Accessor,
        field: &str,
        decode: impl Fn(&[u8]) -> T,
    ) -> Result<Vec<T>> {
        let count = acc.count();
        let elem = acc.data_type().size() * acc.dimensions().multiplicity();
        let name = format!("accessors[{}]", acc.index());
        let mut out = match acc.view() {
            Some(view) => {
                let bytes = self.view_bytes(&view, field)?;
                // glTF 2.0, 3.6.2.4: offsets (into the view and into the buffer) and strides are
                // multiples of the component size.
                let component = acc.data_type().size();
                let misaligned = |what: &str, value: usize| {
                    self.bad(
                        field,
                        format!(
                            "{what} {value} is not a multiple of the {component}-byte components of {name}"
                        ),
                    )
                };
                if acc.offset() % component != 0 {
                    return Err(misaligned(&format!("{name}.byteOffset"), acc.offset()));
                }
                if (view.offset() + acc.offset()) % component != 0 {
                    return Err(misaligned(
                        &format!("bufferViews[{}].byteOffset + {name}.byteOffset", view.index()),
                        view.offset() + acc.offset(),
                    ));
                }
                if let Some(st) = view.stride().filter(|st| st % component != 0) {
                    return Err(misaligned(&format!("bufferViews[{}].byteStride", view.index()), st));
                }
                let stride = view.stride().unwrap_or(elem);
                if stride < elem {
                    return Err(self.bad(
                        field,
                        format!(
                            "bufferViews[{}].byteStride {stride} is smaller than the {elem}-byte elements of {name}",
                            view.index()
                        ),
                    ));
                }
                if count == 0 {
                    Vec::new()
                } else {
                    let start = acc.offset();
                    let end = (count - 1)
                        .checked_mul(stride)
                        .and_then(|s| s.checked_add(elem))
                        .and_then(|s| s.checked_add(start))
                        .filter(|&end| end <= bytes.len())
                        .ok_or_else(|| {
                            self.bad(
                                field,
                                format!(
                                    "{name} reads {count} elements of {elem} bytes (stride {stride}) from byte \
                                     {start}, past the end of the {}-byte bufferViews[{}]",
                                    bytes.len(),
                                    view.index()
                                ),
                            )
                        })?;
                    bytes[start..end]
                        .chunks(stride)
                        .map(|c| c.get(..elem).map(&decode).unwrap_or_default())
                        .collect()
                }
            }
            // No buffer view: all zeros, then the sparse values (the callers bound `count`).
            None => vec![T::default(); count],
        };
        if let Some(sparse) = acc.sparse() {
            let n = sparse.count();
            if n > count {
                return Err(
                    self.bad(field, format!("{name}.sparse.count {n} exceeds the accessor's count {count}"))
                );
            }
            let indices = sparse.indices();
            let index_size = match indices.index_type() {
                ::gltf::accessor::sparse::IndexType::U8 => 1,
                ::gltf::accessor::sparse::IndexType::U16 => 2,
                ::gltf::accessor::sparse::IndexType::U32 => 4,
            };
            fn sub(bytes: &[u8], offset: usize, count: usize, size: usize) -> Option<&[u8]> {
                bytes.get(offset..count.checked_mul(size)?.checked_add(offset)?)
            }
            let past =
                |what: &str| self.bad(field, format!("{name}.sparse.{what} run past their buffer view"));
            let index_bytes = sub(self.view_bytes(&indices.view(), field)?, indices.offset(), n, index_size)
                .ok_or_else(|| past("indices"))?;
            let values = sparse.values();
            let value_bytes = sub(self.view_bytes(&values.view(), field)?, values.offset(), n, elem)
                .ok_or_else(|| past("values"))?;
            for (ib, vb) in index_bytes.chunks_exact(index_size).zip(value_bytes.chunks_exact(elem.max(1))) {
                let i = match index_size {
                    1 => ib[0] as usize,
                    2 => u16::from_le_bytes(le(ib)) as usize,
                    _ => u32::from_le_bytes(le(ib)) as usize,
                };
                let slot = out.get_mut(i).ok_or_else(|| {
                    self.bad(
                        field,
                        format!("{name}.sparse.indices: index {i} is outside the {count} elements"),
                    )
                })?;
                *slot = decode(vb);
            }
        }
        Ok(out)
    }

    /// Reads a VEC3 attribute as f32 (integer types as glTF normalises them).
    fn read_vec3(&self, acc: &::gltf::Accessor, field: &str) -> Result<Vec<[f32; 3]>> {
        if acc.dimensions() != Dimensions::Vec3 {
            return Err(self.bad(
                field,
                format!("must be a VEC3 accessor, accessors[{}] is {:?}", acc.index(), acc.dimensions()),
            ));
        }
        let (ty, normalized) = (acc.data_type(), acc.normalized());
        if ty != DataType::F32 {
            return Err(self.bad(
                field,
                format!(
                    "accessors[{}] holds {ty:?} components: core glTF positions and normals are FLOAT \
                     (integer ones need KHR_mesh_quantization, which vkphong does not support)",
                    acc.index()
                ),
            ));
        }
        let size = ty.size();
        self.read_accessor(acc, field, |b| {
            [0, 1, 2].map(|k| component(b.get(k * size..).unwrap_or(&[]), ty, normalized))
        })
    }

    /// Reads an index accessor (unsigned SCALAR).
    fn read_indices(&self, acc: &::gltf::Accessor, field: &str) -> Result<Vec<u32>> {
        let ty = acc.data_type();
        if acc.dimensions() != Dimensions::Scalar
            || !matches!(ty, DataType::U8 | DataType::U16 | DataType::U32)
        {
            return Err(self.bad(
                field,
                format!(
                    "indices must be unsigned SCALAR values, accessors[{}] is {:?} {:?}",
                    acc.index(),
                    acc.dimensions(),
                    ty
                ),
            ));
        }
        if let Some(view) = acc.view().filter(|v| v.stride().is_some()) {
            return Err(self.bad(
                field,
                format!(
                    "bufferViews[{}].byteStride is set, but index data must be tightly packed (glTF allows \
                     byteStride for vertex attributes only)",
                    view.index()
                ),
            ));
        }
        self.read_accessor(acc, field, |b| match ty {
            DataType::U8 => u8::from_le_bytes(le(b)) as u32,
            DataType::U16 => u16::from_le_bytes(le(b)) as u32,
            _ => u32::from_le_bytes(le(b)),
        })
    }

    /// Decodes every primitive of a mesh in model space.
    fn decode_mesh(
        &self,
        mesh: &::gltf::Mesh,
        default_material: u32,
        generated: &mut usize,
        incomplete: &mut usize,
    ) -> Result<Vec<Primitive>> {
        let mut out = Vec::new();
        for prim in mesh.primitives() {
            let field = format!("meshes[{}].primitives[{}]", mesh.index(), prim.index());
            let pos_acc = prim
                .get(&Semantic::Positions)
                .ok_or_else(|| self.bad(&field, "has no POSITION attribute"))?;
            let pos_field = format!("{field}.attributes.POSITION");
            let positions = self.read_vec3(&pos_acc, &pos_field)?;
            if let Some(k) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
                return Err(self.bad(pos_field, format!("vertex {k} is not finite: {:?}", positions[k])));
            }
            let sequence = match prim.indices() {
                Some(acc) => {
                    let idx_field = format!("{field}.indices");
                    let idx = self.read_indices(&acc, &idx_field)?;
                    if let Some(k) = idx.iter().position(|&i| i as usize >= positions.len()) {
                        return Err(self.bad(
                            idx_field,
                            format!(
                                "index {} (at {k}) is out of range for {} vertices",
                                idx[k],
                                positions.len()
                            ),
                        ));
                    }
                    idx
                }
                None => (0..positions.len() as u32).collect(),
            };
            if prim.mode() == Mode::Triangles && sequence.len() % 3 != 0 {
                *incomplete += 1;
            }
            let triangles = triangle_list(prim.mode(), &sequence);
            let normals = match prim.get(&Semantic::Normals) {
                Some(acc) => {
                    let nrm_field = format!("{field}.attributes.NORMAL");
                    if acc.count() != positions.len() {
                        return Err(self.bad(
                            nrm_field,
                            format!("has {} elements but POSITION has {}", acc.count(), positions.len()),
                        ));
                    }
                    let mut normals = self.read_vec3(&acc, &nrm_field)?;
                    let bad = |n: &[f32; 3]| {
                        let v = DVec3::from(n.map(f64::from));
                        !v.is_finite() || v.length_squared() == 0.0
                    };
                    if normals.iter().any(bad) {
                        let fallback = mesh::vertex_normals(&positions, &triangles);
                        for (n, f) in normals.iter_mut().zip(fallback) {
                            if bad(n) {
                                *n = f;
                            }
                        }
                    }
                    normals
                }
                None => {
                    *generated += 1;
                    mesh::vertex_normals(&positions, &triangles)
                }
            };
            let material = prim.material().index().map_or(default_material, |i| i as u32);
            out.push(Primitive { positions, normals, triangles, material });
        }
        Ok(out)
    }

    /// Transforms a mesh instance's primitives to world space and appends them to `out`.
    fn place(&self, prims: &[Primitive], inst: &Instance, out: &mut Mesh) -> Result<()> {
        let m3 = DMat3::from_mat4(inst.world);
        let det = m3.determinant();
        // Cofactor matrix = det x inverse transpose: the normal matrix up to a positive factor once its
        // sign is fixed, and defined for singular matrices too.
        let (c0, c1, c2) = (m3.x_axis, m3.y_axis, m3.z_axis);
        let sign = if det < 0.0 { -1.0 } else { 1.0 };
        let normal_matrix = DMat3::from_cols(c1.cross(c2), c2.cross(c0), c0.cross(c1)) * sign;
        for prim in prims {
            let mut vertices = Vec::with_capacity(prim.positions.len());
            for (p, n) in prim.positions.iter().zip(&prim.normals) {
                let wp = inst.world.transform_point3(DVec3::from(p.map(f64::from)));
                if !(wp.is_finite() && wp.abs().max_element() <= COORD_LIMIT) {
                    return Err(self.bad(
                        format!("nodes[{}]", inst.node),
                        format!(
                            "places a vertex of meshes[{}] at {wp}, outside +-2^62 (4.6e18)",
                            inst.mesh.index()
                        ),
                    ));
                }
                let wn = (normal_matrix * DVec3::from(n.map(f64::from))).normalize_or_zero();
                let wn = if wn == DVec3::ZERO { DVec3::Z } else { wn };
                vertices.push(Vertex {
                    position: [wp.x as f32, wp.y as f32, wp.z as f32],
                    normal: [wn.x as f32, wn.y as f32, wn.z as f32],
                    material: prim.material,
                });
            }
            let indices = if det < 0.0 {
                prim.triangles.chunks_exact(3).flat_map(|t| [t[0], t[2], t[1]]).collect()
            } else {
                prim.triangles.clone()
            };
            out.append(Mesh { vertices, indices });
        }
        Ok(())
    }

    /// The Phong material table: every glTF material, then the default one.
    fn materials(&self, ambient_factor: f64) -> Result<Vec<Material>> {
        let mut out = Vec::new();
        for m in self.doc.materials() {
            let i = m.index().unwrap_or(0);
            let field = |name: &str| format!("materials[{i}].{name}");
            // The glTF ranges: factors in [0, 1] (up to 1e-6 beyond, for exporters' rounding, which
            // the clamps below absorb), the specular colour any finite value >= 0.
            let within = |name: &str, v: &[f32], hi: f64| {
                if v.iter().all(|&c| c.is_finite() && c as f64 >= -1e-6 && c as f64 <= hi + 1e-6) {
                    Ok(())
                } else {
                    let range = if hi.is_finite() { format!("0 to {hi}") } else { "finite and >= 0".into() };
                    Err(self.bad(field(name), format!("must be {range}, got {v:?}")))
                }
            };
            let finite = |name: &str, v: &[f32]| within(name, v, f64::INFINITY);
            let unit = |name: &str, v: &[f32]| within(name, v, 1.0);
            let pbr = m.pbr_metallic_roughness();
            let bc = pbr.base_color_factor();
            unit("pbrMetallicRoughness.baseColorFactor", &bc)?;
            unit("pbrMetallicRoughness.metallicFactor", &[pbr.metallic_factor()])?;
            unit("pbrMetallicRoughness.roughnessFactor", &[pbr.roughness_factor()])?;
            let base = DVec3::new(bc[0] as f64, bc[1] as f64, bc[2] as f64).clamp(DVec3::ZERO, DVec3::ONE);
            let metallic = (pbr.metallic_factor() as f64).clamp(0.0, 1.0);
            let r = (pbr.roughness_factor() as f64).clamp(0.01, 1.0);
            let f0 = match m.specular() {
                Some(s) => {
                    let color = s.specular_color_factor();
                    finite("extensions.KHR_materials_specular.specularColorFactor", &color)?;
                    unit("extensions.KHR_materials_specular.specularFactor", &[s.specular_factor()])?;
                    let color = DVec3::from(color.map(f64::from)).max(DVec3::ZERO);
                    (0.04 * color * (s.specular_factor() as f64).max(0.0)).min(DVec3::ONE)
                }
                None => DVec3::splat(0.04),
            };
            let kd = base * (1.0 - metallic);
            out.push(Material {
                name: m.name().map(str::to_owned),
                ka: kd * ambient_factor,
                kd,
                ks: f0 * (1.0 - metallic) + base * metallic,
                shininess: (2.0 / r.powi(4) - 2.0).clamp(0.0, 10_000.0),
            });
        }
        Ok(out)
    }

    /// The lights in world space and the exposure applied to them.
    fn lights(
        &self,
        nodes: &[(::gltf::khr_lights_punctual::Light, usize, DMat4)],
        mesh: &Mesh,
        exposure: Option<f64>,
    ) -> Result<(Vec<Light>, f64)> {
        use ::gltf::khr_lights_punctual::Kind;
        let (center, diagonal) = match mesh.bounds() {
            Some((lo, hi)) => ((lo + hi) / 2.0, (hi - lo).length()),
            None => (DVec3::ZERO, 0.0),
        };
        // (light, unscaled colour x intensity, unscaled contribution at the scene)
        let mut placed = Vec::with_capacity(nodes.len());
        for (light, node, world) in nodes {
            let field =
                |name: &str| format!("extensions.KHR_lights_punctual.lights[{}].{name}", light.index());
            let color = light.color();
            if !color.iter().all(|c| c.is_finite() && *c >= 0.0) {
                return Err(self.bad(field("color"), format!("must be finite and >= 0, got {color:?}")));
            }
            let intensity = light.intensity() as f64;
            if !intensity.is_finite() || intensity < 0.0 {
                return Err(self.bad(field("intensity"), format!("must be finite and >= 0, got {intensity}")));
            }
            let radiant = DVec3::from(color.map(f64::from)) * intensity;
            let position = world.transform_point3(DVec3::ZERO);
            // Unit length without overflow or underflow (a chain of node scales can reach 1e180 or
            // 1e-180); only a truly collapsed axis is zero.
            let axis = crate::model::unit_direction(world.transform_vector3(DVec3::NEG_Z));
            let has_axis = axis.is_finite() && axis != DVec3::ZERO;
            if !has_axis && !matches!(light.kind(), Kind::Point) {
                let why = if axis.is_finite() {
                    "collapses its -Z axis (zero scale)"
                } else {
                    "scales its -Z axis past f64 (the node scales multiply beyond 1e308)"
                };
                return Err(self.bad(
                    format!("nodes[{node}]"),
                    format!("the light's node transform {why}, so it has no direction"),
                ));
            }
            let at_scene = |value: f64| {
                let d = position.distance(center).max(1e-3 * diagonal);
                if d > 0.0 {
                    value / (d * d)
                } else {
                    value
                }
            };
            let range = match light.range() {
                None => None,
                Some(r) if r.is_finite() && r > 0.0 => Some(r as f64),
                Some(r) => {
                    return Err(self.bad(field("range"), format!("must be a finite distance > 0, got {r}")))
                }
            };
            let (l, contribution) = match light.kind() {
                Kind::Directional => (
                    Light::Directional(DirectionalLight {
                        direction: axis,
                        diffuse: radiant,
                        specular: radiant,
                        space: Space::World,
                    }),
                    radiant.max_element(),
                ),
                Kind::Point => (
                    Light::Point(PointLight {
                        range,
                        position,
                        diffuse: radiant,
                        specular: radiant,
                        attenuation: Attenuation::INVERSE_SQUARE,
                        space: Space::World,
                    }),
                    at_scene(radiant.max_element()),
                ),
                Kind::Spot { inner_cone_angle, outer_cone_angle } => {
                    let (inner, outer) = (inner_cone_angle as f64, outer_cone_angle as f64);
                    if !inner.is_finite() || !outer.is_finite() {
                        return Err(self.bad(
                            field("spot"),
                            format!("cone angles must be finite, got {inner} and {outer}"),
                        ));
                    }
                    // glTF: 0 <= inner < outer <= pi/2. Beyond f32 rounding slop that is an error, not
                    // something to guess at; within it, and for a gap too small for the falloff's
                    // 1 / (cos inner - cos outer), the angles are clamped.
                    let half_pi = std::f64::consts::FRAC_PI_2;
                    if !(outer > 0.0 && outer <= half_pi + CONE_SLOP) {
                        return Err(self.bad(
                            field("spot.outerConeAngle"),
                            format!("must be above 0 and at most pi/2 (glTF), got {outer}"),
                        ));
                    }
                    if !(inner >= -CONE_SLOP && inner < outer) {
                        return Err(self.bad(
                            field("spot.innerConeAngle"),
                            format!(
                                "must be at least 0 and below outerConeAngle {outer} (glTF), got {inner}"
                            ),
                        ));
                    }
                    let outer = outer.clamp(MIN_CONE_GAP, half_pi);
                    let inner = inner.clamp(0.0, outer - MIN_CONE_GAP);
                    (
                        Light::Spot(SpotLight {
                            range,
                            position,
                            direction: axis,
                            diffuse: radiant,
                            specular: radiant,
                            attenuation: Attenuation::INVERSE_SQUARE,
                            inner_cone: inner,
                            outer_cone: outer,
                            space: Space::World,
                        }),
                        at_scene(radiant.max_element()),
                    )
                }
            };
            placed.push((l, contribution, light.index()));
        }
        let scale = match exposure {
            Some(e) => e,
            None => {
                let brightest = placed.iter().map(|(_, c, _)| *c).fold(0.0f64, f64::max);
                if brightest > 0.0 && brightest.is_finite() {
                    1.0 / brightest
                } else {
                    1.0
                }
            }
        };
        // A colour the exposure scales past f32 is the exposure's doing: name it with the light.
        let lights = placed
            .into_iter()
            .map(|(mut l, _, index)| {
                let brightest = match &mut l {
                    Light::Point(p) => {
                        (p.diffuse, p.specular) = (p.diffuse * scale, p.specular * scale);
                        p.diffuse.max_element().max(p.specular.max_element())
                    }
                    Light::Directional(d) => {
                        (d.diffuse, d.specular) = (d.diffuse * scale, d.specular * scale);
                        d.diffuse.max_element().max(d.specular.max_element())
                    }
                    Light::Spot(s) => {
                        (s.diffuse, s.specular) = (s.diffuse * scale, s.specular * scale);
                        s.diffuse.max_element().max(s.specular.max_element())
                    }
                    Light::Ambient(c) => {
                        *c *= scale;
                        c.max_element()
                    }
                };
                if brightest.is_nan() || brightest > f32::MAX as f64 {
                    return Err(self.bad(
                        format!("extensions.KHR_lights_punctual.lights[{index}]"),
                        format!(
                            "color x intensity x exposure ({scale:e}) is {brightest:e}, beyond f32's 3.4e38; \
                             lower the exposure (--exposure)"
                        ),
                    ));
                }
                Ok(l)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((lights, scale))
    }

    /// A camera node instance, or why it cannot be used.
    fn camera(
        &self,
        node: &::gltf::Node,
        camera: &::gltf::Camera,
        world: DMat4,
    ) -> Result<Camera, InvalidCamera> {
        let bad = |field: String, message: String| InvalidCamera {
            file: self.file.clone(),
            field,
            message,
            node: node.index(),
        };
        let (scale, rotation, translation) = world.to_scale_rotation_translation();
        if !(rotation.is_finite() && translation.is_finite() && scale.abs().min_element() > 0.0) {
            let message = "the camera's transform is degenerate (zero scale)".to_owned();
            return Err(bad(format!("nodes[{}]", node.index()), message));
        }
        let cam_field = |name: &str| format!("cameras[{}].{name}", camera.index());
        let check = |name: &str, v: f64, ok: bool, rule: &str| {
            if v.is_finite() && ok {
                Ok(v)
            } else {
                Err(bad(cam_field(name), format!("must be {rule}, got {v}")))
            }
        };
        // The gltf crate's `projection` unwraps the object its `type` names: check it is there (and
        // that only it is: glTF allows exactly one).
        let json = &self.doc.as_json().cameras[camera.index()];
        let (has_p, has_o) = (json.perspective.is_some(), json.orthographic.is_some());
        let named = match json.type_ {
            ::gltf::json::validation::Checked::Valid(::gltf::json::camera::Type::Perspective) => {
                "perspective"
            }
            ::gltf::json::validation::Checked::Valid(::gltf::json::camera::Type::Orthographic) => {
                "orthographic"
            }
            _ => return Err(bad(cam_field("type"), "must be \"perspective\" or \"orthographic\"".into())),
        };
        let present = if named == "perspective" { has_p } else { has_o };
        if !present {
            return Err(bad(
                cam_field(named),
                format!("missing: the camera's type is \"{named}\" but it has no \"{named}\" object"),
            ));
        }
        if has_p && has_o {
            let other = if named == "perspective" { "orthographic" } else { "perspective" };
            return Err(bad(
                cam_field(other),
                format!("a camera has one projection object, the one its type names (\"{named}\")"),
            ));
        }
        let projection = match camera.projection() {
            ::gltf::camera::Projection::Perspective(p) => {
                let yfov = p.yfov() as f64;
                let yfov =
                    check("perspective.yfov", yfov, yfov > 0.0 && yfov < std::f64::consts::PI, "in (0, pi)")?;
                let aspect = p
                    .aspect_ratio()
                    .map(|a| check("perspective.aspectRatio", a as f64, a > 0.0, "> 0"))
                    .transpose()?;
                // The spec asks for znear > 0; exporters write 0 too, and the renderer fits it to the
                // scene (View::fit_depth).
                let znear = check("perspective.znear", p.znear() as f64, p.znear() >= 0.0, ">= 0")?;
                let zfar = p
                    .zfar()
                    .map(|z| check("perspective.zfar", z as f64, z as f64 > znear, "> znear"))
                    .transpose()?;
                Projection::Perspective { yfov, aspect, znear, zfar }
            }
            ::gltf::camera::Projection::Orthographic(o) => {
                let xmag =
                    check("orthographic.xmag", o.xmag() as f64, o.xmag() != 0.0, "finite and not zero")?;
                let ymag =
                    check("orthographic.ymag", o.ymag() as f64, o.ymag() != 0.0, "finite and not zero")?;
                let znear = check("orthographic.znear", o.znear() as f64, o.znear() >= 0.0, ">= 0")?;
                let zfar = check("orthographic.zfar", o.zfar() as f64, o.zfar() as f64 > znear, "> znear")?;
                Projection::Orthographic { xmag, ymag, znear, zfar }
            }
        };
        Ok(Camera {
            name: camera.name().or(node.name()).map(str::to_owned),
            view_to_world: DMat4::from_rotation_translation(rotation.normalize(), translation),
            projection,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::{json, Value};

    fn b64(bytes: &[u8]) -> String {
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

    fn floats(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|f| f.to_le_bytes()).collect()
    }

    /// A buffer of `bytes` as a data URI, and a byte-length view over all of it.
    fn buffer(bytes: &[u8]) -> (Value, Value) {
        let uri = format!("data:application/octet-stream;base64,{}", b64(bytes));
        (
            json!([{ "byteLength": bytes.len(), "uri": uri }]),
            json!([{ "buffer": 0, "byteLength": bytes.len() }]),
        )
    }

    fn run(doc: &Value) -> Result<GltfScene> {
        parse(Path::new("t.gltf"), doc.to_string().as_bytes(), &ImportOptions::default())
    }

    fn err(doc: &Value) -> String {
        match run(doc) {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        }
    }

    fn glb(json: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
        let pad = |v: &[u8], with: u8| {
            let mut v = v.to_vec();
            while v.len() % 4 != 0 {
                v.push(with);
            }
            v
        };
        let json = pad(json, b' ');
        let mut body = Vec::new();
        body.extend((json.len() as u32).to_le_bytes());
        body.extend(b"JSON");
        body.extend(&json);
        if let Some(bin) = bin {
            let bin = pad(bin, 0);
            body.extend((bin.len() as u32).to_le_bytes());
            body.extend(b"BIN\0");
            body.extend(&bin);
        }
        let mut out = b"glTF".to_vec();
        out.extend(2u32.to_le_bytes());
        out.extend((12 + body.len() as u32).to_le_bytes());
        out.extend(body);
        out
    }

    /// A unit square in the XY plane (4 vertices) as one primitive with `mode` and optional `indices`.
    fn square(mode: u32, indices: Option<&[u16]>, nodes: Value) -> Value {
        let mut bytes = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
        // Non-indexed TRIANGLES draw the first three corners (a multiple of 3 vertices).
        let count = if mode == 4 && indices.is_none() { 3 } else { 4 };
        let mut accessors =
            vec![json!({ "bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3" })];
        let mut views = vec![json!({ "buffer": 0, "byteLength": 48 })];
        let mut prim = json!({ "attributes": { "POSITION": 0 }, "mode": mode });
        if let Some(idx) = indices {
            let start = bytes.len();
            bytes.extend(idx.iter().flat_map(|i| i.to_le_bytes()));
            views.push(json!({ "buffer": 0, "byteOffset": start, "byteLength": idx.len() * 2 }));
            accessors.push(
                json!({ "bufferView": 1, "componentType": 5123, "count": idx.len(), "type": "SCALAR" }),
            );
            prim["indices"] = json!(1);
        }
        let (buffers, _) = buffer(&bytes);
        json!({
            "asset": { "version": "2.0" },
            "scenes": [{ "nodes": (0..nodes.as_array().unwrap().len()).collect::<Vec<_>>() }],
            "nodes": nodes,
            "meshes": [{ "primitives": [prim] }],
            "accessors": accessors,
            "bufferViews": views,
            "buffers": buffers,
        })
    }

    fn face(m: &Mesh, t: usize) -> DVec3 {
        let [a, b, c] = [0, 1, 2].map(|k| m.vertices[m.indices[3 * t + k] as usize].position);
        DVec3::from(mesh::face_normal(a, b, c).unwrap().map(f64::from))
    }

    fn normal(v: &Vertex) -> DVec3 {
        DVec3::from(v.normal.map(f64::from))
    }

    #[test]
    fn base64_and_uris() {
        for len in 0..10 {
            let data: Vec<u8> = (0..len as u8).map(|i| i.wrapping_mul(37).wrapping_add(200)).collect();
            assert_eq!(base64_decode(&b64(&data)).unwrap(), data);
            assert_eq!(base64_decode(b64(&data).trim_end_matches('=')).unwrap(), data);
        }
        assert_eq!(base64_decode("-_8=").unwrap(), base64_decode("+/8=").unwrap());
        assert!(base64_decode("A").is_err());
        assert!(base64_decode("AA===").is_err());
        assert!(base64_decode("AA A").unwrap_err().contains("offset 2"));
        assert_eq!(percent_decode("a%20b%C3%A9.bin").as_deref(), Some("a bé.bin"));
        assert_eq!(percent_decode("%2"), None);
        assert_eq!(percent_decode("%+1"), None);
        assert_eq!(percent_decode("%FF"), None, "not UTF-8");
        assert!(has_scheme("https://x") && has_scheme("file:///x") && has_scheme("c:x"));
        assert!(!has_scheme("dir/file.bin") && !has_scheme("../a:b") && !has_scheme("1a:b"));
    }

    #[cfg(unix)]
    #[test]
    fn buffer_uris_must_name_regular_files() {
        // A relative URI may climb out of the file's folder; one that reaches /dev/zero must not read
        // forever (found by reading the fuzz target's URI handling), nor may a folder be read.
        let dir = std::env::temp_dir().join(format!("vkphong-gltf-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let depth = dir.canonicalize().unwrap().components().count() - 1;
        let doc = square(4, None, json!([{ "mesh": 0 }]));
        for uri in [format!("{}dev/zero", "../".repeat(depth)), ".".into()] {
            let mut d = doc.clone();
            d["buffers"][0]["uri"] = json!(uri);
            let e = parse(&dir.join("t.gltf"), d.to_string().as_bytes(), &ImportOptions::default());
            let e = e.unwrap_err().to_string();
            assert!(e.contains("buffers[0].uri") && e.contains("is not a regular file"), "{e}");
        }
    }

    #[test]
    fn strips_and_fans_become_lists() {
        assert_eq!(triangle_list(Mode::Triangles, &[0, 1, 2, 3, 4]), vec![0, 1, 2]);
        assert_eq!(triangle_list(Mode::TriangleStrip, &[0, 1, 2, 3, 4]), vec![0, 1, 2, 1, 3, 2, 2, 3, 4]);
        assert_eq!(triangle_list(Mode::TriangleFan, &[0, 1, 2, 3]), vec![1, 2, 0, 2, 3, 0]);
        assert!(triangle_list(Mode::TriangleStrip, &[0, 1]).is_empty());
        assert!(triangle_list(Mode::TriangleFan, &[]).is_empty());
        // A primitive too short for one triangle is an error naming it (not "no triangles" later).
        for (mode, idx, needle) in [
            (4, Some(&[0u16, 1][..]), "meshes[0].primitives[0].indices"),
            (5, Some(&[0u16, 1][..]), "meshes[0].primitives[0].indices"),
            (6, Some(&[2u16][..]), "meshes[0].primitives[0].indices"),
        ] {
            let e = err(&square(mode, idx, json!([{ "mesh": 0 }])));
            assert!(e.contains(needle) && e.contains("at least 3 vertices"), "mode {mode}: {e}");
        }

        // Indexed and non-indexed strips and fans of the unit square all face +Z, with generated normals.
        for (mode, idx) in [(5, None), (5, Some(&[0u16, 1, 2, 3][..])), (6, Some(&[0u16, 1, 3, 2][..]))] {
            let s = run(&square(mode, idx, json!([{ "mesh": 0 }]))).unwrap();
            assert_eq!(s.mesh.triangle_count(), 2, "mode {mode}");
            assert_eq!(s.generated_normals, 1);
            for t in 0..2 {
                assert!((face(&s.mesh, t) - DVec3::Z).length() < 1e-6, "mode {mode} triangle {t}");
            }
            assert!(s.mesh.vertices.iter().all(|v| v.normal == [0.0, 0.0, 1.0]));
            assert!(s.mesh.vertices.iter().all(|v| v.material == 0), "the default material");
            assert_eq!(s.materials.len(), 1);
        }
    }

    #[test]
    fn mirrored_nodes_keep_counter_clockwise_fronts() {
        let nodes = json!([{ "mesh": 0, "scale": [-1.0, 1.0, 1.0] }, { "mesh": 0, "matrix": [1,0,0,0, 0,1,0,0, 0,0,-1,0, 0,0,5,1] }]);
        let s = run(&square(4, Some(&[0, 1, 2, 1, 3, 2]), nodes)).unwrap();
        assert_eq!(s.mesh.triangle_count(), 4);
        assert_eq!(s.generated_normals, 1, "one primitive, instanced twice");
        for t in 0..4 {
            let f = face(&s.mesh, t);
            let v = &s.mesh.vertices[s.mesh.indices[3 * t] as usize];
            assert!((f - normal(v)).length() < 1e-6, "triangle {t}: face {f}, vertex normal {:?}", v.normal);
        }
        // The first instance mirrors x: normals stay +Z; the second mirrors z: normals become -Z.
        assert!(s.mesh.vertices[..4].iter().all(|v| v.normal == [0.0, 0.0, 1.0] && v.position[0] <= 0.0));
        assert!(s.mesh.vertices[4..].iter().all(|v| v.normal == [0.0, 0.0, -1.0] && v.position[2] == 5.0));
    }

    #[test]
    fn normals_use_the_inverse_transpose_and_parents_multiply() {
        // One triangle in the plane x + z = 1 with its normal in the file, under a parent translated by
        // (10, 0, 0) and a child scaled by (2, 1, 1) and rotated 90 degrees about Z.
        let mut bytes = floats(&[1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
        let n = std::f32::consts::FRAC_1_SQRT_2;
        bytes.extend(floats(&[n, 0.0, n, n, 0.0, n, n, 0.0, n]));
        let (buffers, _) = buffer(&bytes);
        let q = (std::f64::consts::FRAC_PI_4.sin(), std::f64::consts::FRAC_PI_4.cos());
        let doc = json!({
            "asset": { "version": "2.0" },
            "scene": 0,
            "scenes": [{ "nodes": [0] }],
            "nodes": [
                { "translation": [10.0, 0.0, 0.0], "children": [1] },
                { "mesh": 0, "scale": [2.0, 1.0, 1.0], "rotation": [0.0, 0.0, q.0, q.1] },
            ],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "NORMAL": 1 } }] }],
            "accessors": [
                { "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3" },
                { "bufferView": 0, "byteOffset": 36, "componentType": 5126, "count": 3, "type": "VEC3" },
            ],
            "bufferViews": [{ "buffer": 0, "byteLength": 72 }],
            "buffers": buffers,
        });
        let s = run(&doc).unwrap();
        assert_eq!(s.generated_normals, 0);
        let world = DMat4::from_translation(DVec3::new(10.0, 0.0, 0.0))
            * DMat4::from_scale_rotation_translation(
                DVec3::new(2.0, 1.0, 1.0),
                DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2),
                DVec3::ZERO,
            );
        let expected_n = DMat3::from_mat4(world).inverse().transpose() * DVec3::new(1.0, 0.0, 1.0);
        let expected_n = expected_n.normalize();
        assert!((expected_n - DVec3::new(0.0, 1.0, 2.0).normalize()).length() < 1e-9);
        let p0 = DVec3::from(s.mesh.vertices[0].position.map(f64::from));
        assert!((p0 - world.transform_point3(DVec3::X)).length() < 1e-6, "{p0}");
        for v in &s.mesh.vertices {
            assert!((normal(v) - expected_n).length() < 1e-6, "{:?} vs {expected_n}", v.normal);
        }
        // The transformed normal is perpendicular to the transformed triangle.
        assert!(face(&s.mesh, 0).cross(expected_n).length() < 1e-6);
    }

    #[test]
    fn materials_map_pbr_to_phong() {
        let mut doc = square(4, Some(&[0, 1, 2]), json!([{ "mesh": 0 }]));
        doc["meshes"][0]["primitives"][0]["material"] = json!(1);
        doc["materials"] = json!([
            { "name": "rough", "pbrMetallicRoughness": { "baseColorFactor": [0.2, 0.4, 0.6, 0.5], "metallicFactor": 0.0, "roughnessFactor": 1.0 } },
            {
                "pbrMetallicRoughness": { "baseColorFactor": [0.5, 0.25, 1.0, 1.0], "metallicFactor": 0.5, "roughnessFactor": 0.5 },
                "extensions": { "KHR_materials_specular": { "specularFactor": 0.5, "specularColorFactor": [1.0, 0.5, 2.0] } }
            },
            { "pbrMetallicRoughness": { "baseColorFactor": [1.0000001, -1e-7, 0.5, 1.0], "roughnessFactor": 0.0 } },
            {}
        ]);
        // Factors outside glTF's [0, 1] (beyond exporters' rounding) are refused, naming the field.
        for (key, bad) in [
            ("baseColorFactor", json!([2.0, 0.5, 0.5, 1.0])),
            ("baseColorFactor", json!([0.5, -1.0, 0.5, 1.0])),
            ("roughnessFactor", json!(2.0)),
            ("metallicFactor", json!(-0.5)),
        ] {
            let mut d = doc.clone();
            d["materials"][0]["pbrMetallicRoughness"][key] = bad;
            let e = run(&d).unwrap_err().to_string();
            assert!(
                e.contains(&format!("materials[0].pbrMetallicRoughness.{key}")) && e.contains("0 to 1"),
                "{e}"
            );
        }
        let mut d = doc.clone();
        d["materials"][1]["extensions"]["KHR_materials_specular"]["specularFactor"] = json!(-2.0);
        let e = run(&d).unwrap_err().to_string();
        assert!(e.contains("materials[1].extensions.KHR_materials_specular.specularFactor"), "{e}");
        // A file may require the extension (gltf-json's own list of extensions it accepts as
        // required leaves it out).
        let mut d = doc.clone();
        d["extensionsUsed"] = json!(["KHR_materials_specular"]);
        d["extensionsRequired"] = json!(["KHR_materials_specular"]);
        let required = run(&d).unwrap();
        assert_eq!(required.materials[1].ks, run(&doc).unwrap().materials[1].ks);
        d["extensionsUsed"] = json!(["KHR_materials_specular", "EXT_unknown"]);
        d["extensionsRequired"] = json!(["KHR_materials_specular", "EXT_unknown"]);
        let e = run(&d).unwrap_err().to_string();
        assert!(e.contains("extensionsRequired[1]"), "{e}");
        let s = run(&doc).unwrap();
        assert_eq!(s.materials.len(), 4, "no default material: every primitive has one");
        assert_eq!(s.double_sided, [false; 4], "glTF's default");
        let mut two = doc.clone();
        two["materials"][2]["doubleSided"] = json!(true);
        assert_eq!(run(&two).unwrap().double_sided, [false, false, true, false]);
        assert!(s.mesh.vertices.iter().all(|v| v.material == 1));
        let close = |a: DVec3, b: DVec3| (a - b).abs().max_element() < 1e-6;

        let m = &s.materials[0];
        assert_eq!(m.name.as_deref(), Some("rough"));
        assert!(close(m.kd, DVec3::new(0.2, 0.4, 0.6)) && close(m.ks, DVec3::splat(0.04)));
        assert!(close(m.ka, m.kd * 0.2));
        assert_eq!(m.shininess, 0.0, "2 / 1 - 2");

        let m = &s.materials[1];
        assert_eq!(m.name, None);
        let base = DVec3::new(0.5, 0.25, 1.0);
        let f0 = DVec3::new(0.02, 0.01, 0.04);
        assert!(close(m.kd, base * 0.5), "{}", m.kd);
        assert!(close(m.ks, f0 * 0.5 + base * 0.5), "{}", m.ks);
        assert!((m.shininess - 30.0).abs() < 1e-6, "2 / 0.5^4 - 2 = 30, got {}", m.shininess);

        // Rounding just past [0, 1] is clamped; roughness 0 gives the largest exponent; metallic
        // defaults to 1.
        let m = &s.materials[2];
        assert!(close(m.ks, DVec3::new(1.0, 0.0, 0.5)) && m.kd == DVec3::ZERO);
        assert_eq!(m.shininess, 10_000.0);
        // An empty material is glTF's default: white, metallic 1, roughness 1.
        let m = &s.materials[3];
        assert!(close(m.ks, DVec3::ONE) && m.kd == DVec3::ZERO && m.shininess == 0.0);
        // A primitive without a material gets glTF's default, appended to the table.
        let mut d = doc.clone();
        d["meshes"][0]["primitives"][0].as_object_mut().unwrap().remove("material");
        let s = run(&d).unwrap();
        assert_eq!(s.materials.len(), 5);
        assert!(s.mesh.vertices.iter().all(|v| v.material == 4));
        let d = Material::default();
        let m = &s.materials[4];
        assert!(m.name.is_none() && m.kd == d.kd && m.ks == d.ks && m.shininess == d.shininess);
        assert!(close(m.ka, d.kd * 0.2));
    }

    fn lights_doc(lights: Value, nodes: Value) -> Value {
        let count = nodes.as_array().unwrap().len();
        let mut doc = square(4, Some(&[0, 1, 2, 1, 3, 2]), json!([{ "mesh": 0 }]));
        let mut all = vec![json!({ "mesh": 0 })];
        all.extend(nodes.as_array().unwrap().iter().cloned());
        doc["nodes"] = json!(all);
        doc["scenes"] = json!([{ "nodes": (0..=count).collect::<Vec<_>>() }]);
        doc["extensionsUsed"] = json!(["KHR_lights_punctual"]);
        doc["extensions"] = json!({ "KHR_lights_punctual": { "lights": lights } });
        doc
    }

    #[test]
    fn lights_are_placed_and_scaled() {
        use std::f64::consts::FRAC_PI_2;
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // The square's bounds centre is (0.5, 0.5, 0).
        let doc = lights_doc(
            json!([
                { "type": "directional", "intensity": 10.0, "color": [1.0, 0.5, 0.0] },
                { "type": "point", "intensity": 100.0, "range": 3.0 },
                { "type": "spot", "intensity": 1.0, "spot": {} },
                { "type": "spot", "intensity": 1.0, "spot": { "innerConeAngle": FRAC_PI_2 - 1e-5, "outerConeAngle": FRAC_PI_2 + 5e-7 } },
            ]),
            json!([
                { "extensions": { "KHR_lights_punctual": { "light": 0 } }, "rotation": [0.0, h, 0.0, h] },
                { "extensions": { "KHR_lights_punctual": { "light": 1 } }, "translation": [0.5, 0.5, 5.0] },
                { "extensions": { "KHR_lights_punctual": { "light": 2 } }, "translation": [0.0, 0.0, 30.0], "scale": [3.0, 3.0, 3.0] },
                { "extensions": { "KHR_lights_punctual": { "light": 3 } } },
            ]),
        );
        let s = run(&doc).unwrap();
        // Contributions: directional 10, point 100 / 25 = 4, spots 1 / 900 and 1 / (0.5^2 + 0.5^2).
        assert!((s.light_scale - 0.1).abs() < 1e-9, "{}", s.light_scale);
        assert_eq!(s.lights.len(), 4);
        let Light::Directional(d) = &s.lights[0] else { panic!("{:?}", s.lights[0]) };
        // Rotated 90 degrees about +Y, local -Z becomes world -X.
        assert!((d.direction - DVec3::NEG_X).length() < 1e-6, "{}", d.direction);
        assert!((d.diffuse - DVec3::new(1.0, 0.5, 0.0)).length() < 1e-9 && d.specular == d.diffuse);
        let Light::Point(p) = &s.lights[1] else { panic!() };
        assert_eq!(p.position, DVec3::new(0.5, 0.5, 5.0));
        assert_eq!(p.attenuation, Attenuation::INVERSE_SQUARE);
        assert!((p.diffuse - DVec3::splat(10.0)).length() < 1e-9);
        let Light::Spot(sp) = &s.lights[2] else { panic!() };
        assert_eq!((sp.inner_cone, sp.outer_cone), (0.0, std::f32::consts::FRAC_PI_4 as f64));
        assert!((sp.direction - DVec3::NEG_Z).length() < 1e-9, "unit length despite the node's scale");
        let Light::Spot(sp) = &s.lights[3] else { panic!() };
        assert_eq!(sp.outer_cone, std::f64::consts::FRAC_PI_2);
        assert!((sp.inner_cone - (std::f64::consts::FRAC_PI_2 - 1e-4)).abs() < 1e-12);

        let scene = crate::model::Scene { lights: s.lights.clone(), ..Default::default() };
        scene.validate("t.gltf").unwrap();

        // An explicit exposure, and no lights at all.
        let s = parse(
            Path::new("t.gltf"),
            doc.to_string().as_bytes(),
            &ImportOptions { exposure: Some(2.0), ..Default::default() },
        )
        .unwrap();
        let Light::Point(p) = &s.lights[1] else { panic!() };
        assert!((p.diffuse - DVec3::splat(200.0)).length() < 1e-9 && s.light_scale == 2.0);
        let s = run(&square(4, None, json!([{ "mesh": 0 }]))).unwrap();
        assert!(s.lights.is_empty() && s.light_scale == 1.0);

        let bad = lights_doc(
            json!([{ "type": "point", "intensity": -1.0 }]),
            json!([{ "extensions": { "KHR_lights_punctual": { "light": 0 } } }]),
        );
        assert!(err(&bad).contains("lights[0].intensity"));
        // Spot cones outside glTF's 0 <= inner < outer <= pi/2 are errors naming the angle.
        for (spot, needle) in [
            (json!({ "innerConeAngle": 0.5, "outerConeAngle": 0.2 }), "lights[0].spot.innerConeAngle"),
            (json!({ "innerConeAngle": 0.3, "outerConeAngle": 0.3 }), "lights[0].spot.innerConeAngle"),
            (json!({ "innerConeAngle": -0.1 }), "lights[0].spot.innerConeAngle"),
            (json!({ "innerConeAngle": 2.0, "outerConeAngle": 3.0 }), "lights[0].spot.outerConeAngle"),
            (json!({ "outerConeAngle": 0.0 }), "lights[0].spot.outerConeAngle"),
        ] {
            let bad = lights_doc(
                json!([{ "type": "spot", "intensity": 1.0, "spot": spot }]),
                json!([{ "extensions": { "KHR_lights_punctual": { "light": 0 } } }]),
            );
            let e = err(&bad);
            assert!(e.contains(needle), "{spot}: {e}");
        }
        // An exposure that scales a light past f32 is named, with the light (not the scene's index).
        let o = ImportOptions { exposure: Some(1e30), ..Default::default() };
        let bright = lights_doc(
            json!([{ "type": "point", "intensity": 1e10 }]),
            json!([{ "extensions": { "KHR_lights_punctual": { "light": 0 } } }]),
        );
        let e = parse(Path::new("t.gltf"), bright.to_string().as_bytes(), &o).unwrap_err().to_string();
        assert!(e.contains("KHR_lights_punctual.lights[0]") && e.contains("--exposure"), "{e}");
        let o = ImportOptions { exposure: Some(f64::NAN), ..Default::default() };
        assert!(parse(Path::new("t.gltf"), doc.to_string().as_bytes(), &o).is_err());
    }

    #[test]
    fn cameras_are_rigid_and_in_traversal_order() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mut doc = square(4, None, json!([{ "mesh": 0 }]));
        doc["cameras"] = json!([
            { "name": "persp", "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.1 } },
            { "type": "orthographic", "orthographic": { "xmag": 2.0, "ymag": 1.0, "znear": 0.5, "zfar": 50.0 } },
        ]);
        doc["nodes"] = json!([
            { "mesh": 0, "children": [1] },
            { "name": "cam-node", "camera": 1, "translation": [1.0, 2.0, 3.0], "scale": [3.0, 3.0, 3.0] },
            { "camera": 0, "rotation": [0.0, 0.0, h, h] },
        ]);
        doc["scenes"] = json!([{ "nodes": [0, 2] }]);
        let s = run(&doc).unwrap();
        assert_eq!(s.cameras.len(), 2);
        let c = s.camera(0).unwrap();
        assert_eq!(c.name.as_deref(), Some("cam-node"));
        assert_eq!(c.projection, Projection::Orthographic { xmag: 2.0, ymag: 1.0, znear: 0.5, zfar: 50.0 });
        assert!((c.view_to_world.transform_point3(DVec3::ZERO) - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
        assert!((c.view_to_world.transform_vector3(DVec3::X) - DVec3::X).length() < 1e-9, "scale removed");
        let c = s.camera(1).unwrap();
        assert_eq!(c.name.as_deref(), Some("persp"));
        let Projection::Perspective { yfov, aspect, znear, zfar } = c.projection else { panic!() };
        assert!(
            (yfov - 0.8).abs() < 1e-6 && (znear - 0.1).abs() < 1e-6 && aspect.is_none() && zfar.is_none()
        );
        assert!((c.view_to_world.transform_vector3(DVec3::X) - DVec3::Y).length() < 1e-6);

        assert!(s.camera(2).unwrap_err().to_string().contains("the scene places 2 camera(s)"));
        // Only the nodes of the scene place cameras; the file's array is counted apart.
        let mut one = doc.clone();
        one["scenes"] = json!([{ "nodes": [2] }]);
        let s1 = run(&one).unwrap();
        assert_eq!((s1.cameras.len(), s1.file_cameras, s.file_cameras), (1, 2, 2));

        // A bad camera fails where it is chosen, naming the file and field; the file still loads and
        // its other camera is usable. glTF camera 1 is instance 0 (node 1), camera 0 instance 1.
        let bad_camera = |doc: &Value, instance: usize| {
            let s = run(doc).unwrap();
            assert!(s.camera(1 - instance).is_ok(), "the other camera stays usable");
            let e = s.camera(instance).unwrap_err();
            assert!(matches!(e, Error::Input { .. }), "{e:?}");
            e.to_string()
        };
        doc["nodes"][1]["scale"] = json!([0.0, 1.0, 1.0]);
        let e = bad_camera(&doc, 0);
        assert!(e.starts_with("t.gltf: nodes[1]: "), "{e}");
        doc["nodes"][1]["scale"] = json!([1.0, 1.0, 1.0]);
        run(&doc).unwrap().camera(0).unwrap();

        // Projections that image nothing are refused, naming the field.
        for (camera, field) in [
            (json!({ "yfov": 0.0, "znear": 0.1 }), "cameras[0].perspective.yfov"),
            (json!({ "yfov": 3.2, "znear": 0.1 }), "cameras[0].perspective.yfov"),
            (json!({ "yfov": 0.8, "znear": -1.0 }), "cameras[0].perspective.znear"),
            (json!({ "yfov": 0.8, "znear": 1.0, "zfar": 0.5 }), "cameras[0].perspective.zfar"),
            (json!({ "yfov": 0.8, "znear": 0.1, "aspectRatio": 0.0 }), "cameras[0].perspective.aspectRatio"),
        ] {
            doc["cameras"][0] = json!({ "type": "perspective", "perspective": camera });
            let e = bad_camera(&doc, 1);
            assert!(e.contains(field), "{field}: {e}");
        }
        doc["cameras"][0] = json!({ "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.1 } });
        for (camera, field) in [
            (json!({ "xmag": 0.0, "ymag": 1.0, "znear": 0.5, "zfar": 50.0 }), "cameras[1].orthographic.xmag"),
            (json!({ "xmag": 2.0, "ymag": 0.0, "znear": 0.5, "zfar": 50.0 }), "cameras[1].orthographic.ymag"),
            (json!({ "xmag": 2.0, "ymag": 1.0, "znear": 5.0, "zfar": 5.0 }), "cameras[1].orthographic.zfar"),
        ] {
            doc["cameras"][1] = json!({ "type": "orthographic", "orthographic": camera });
            let e = bad_camera(&doc, 0);
            assert!(e.contains(field), "{field}: {e}");
        }
    }

    #[test]
    fn a_file_without_scenes_uses_every_root_node() {
        let mut doc = square(4, None, json!([{ "children": [1] }, { "mesh": 0 }, { "mesh": 0 }]));
        doc.as_object_mut().unwrap().remove("scenes");
        let s = run(&doc).unwrap();
        assert_eq!(s.mesh.triangle_count(), 2, "node 1 (child of root 0) and root 2, once each");
    }

    #[test]
    fn sparse_accessors_substitute_values() {
        // Base positions: the square; sparse: vertex 3 moved to (5, 5, 0).
        let mut bytes = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
        bytes.extend(3u16.to_le_bytes());
        bytes.extend([0, 0]);
        bytes.extend(floats(&[5.0, 5.0, 0.0]));
        let (buffers, _) = buffer(&bytes);
        let sparse = json!({ "count": 1, "indices": { "bufferView": 1, "componentType": 5123 }, "values": { "bufferView": 2 } });
        let mut doc = json!({
            "asset": { "version": "2.0" },
            "scenes": [{ "nodes": [0] }],
            "nodes": [{ "mesh": 0 }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 }, "mode": 5 }] }],
            "accessors": [{ "bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "sparse": sparse }],
            "bufferViews": [
                { "buffer": 0, "byteLength": 48 },
                { "buffer": 0, "byteOffset": 48, "byteLength": 2 },
                { "buffer": 0, "byteOffset": 52, "byteLength": 12 },
            ],
            "buffers": buffers,
        });
        let s = run(&doc).unwrap();
        assert_eq!(s.mesh.vertices[3].position, [5.0, 5.0, 0.0]);
        assert_eq!(s.mesh.vertices[2].position, [0.0, 1.0, 0.0]);
        // Without a base view the other elements are zero.
        doc["accessors"][0].as_object_mut().unwrap().remove("bufferView");
        let s = run(&doc).unwrap();
        assert_eq!(s.mesh.vertices[3].position, [5.0, 5.0, 0.0]);
        assert_eq!(s.mesh.vertices[1].position, [0.0, 0.0, 0.0]);
        // A sparse index past the accessor's count.
        bytes[48] = 9;
        doc["buffers"] = buffer(&bytes).0;
        assert!(err(&doc).contains("sparse.indices: index 9"), "{}", err(&doc));
    }

    #[test]
    fn glb_containers() {
        let doc = square(4, None, json!([{ "mesh": 0 }]));
        let mut bin = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
        let mut d = doc.clone();
        d["buffers"] = json!([{ "byteLength": 48 }]);
        let json = d.to_string();
        let bytes = glb(json.as_bytes(), Some(&bin));
        let p = Path::new("t.glb");
        let o = ImportOptions::default();
        assert_eq!(parse(p, &bytes, &o).unwrap().mesh.vertices.len(), 3);

        // An unknown chunk after BIN is ignored.
        let mut extra = bytes.clone();
        extra.extend(4u32.to_le_bytes());
        extra.extend(b"XTRA");
        extra.extend([1, 2, 3, 4]);
        let len = extra.len() as u32;
        extra[8..12].copy_from_slice(&len.to_le_bytes());
        assert!(parse(p, &extra, &o).is_ok());

        let e = |b: &[u8]| parse(p, b, &o).unwrap_err().to_string();
        assert!(e(&glb(json.as_bytes(), None)).contains("buffers[0]: refers to the binary chunk"));
        bin.truncate(40);
        assert!(e(&glb(json.as_bytes(), Some(&bin))).contains("buffers[0].byteLength"));
        let mut short = bytes.clone();
        short[8..12].copy_from_slice(&8u32.to_le_bytes());
        assert!(e(&short).contains("shorter than the header"));
        let mut v1 = bytes.clone();
        v1[4] = 1;
        assert!(e(&v1).contains("version 1 is not supported"));
        let mut huge_chunk = bytes.clone();
        huge_chunk[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(e(&huge_chunk).contains("truncated binary glTF: chunk 0 (JSON) declares"));
        let mut bin_first = bytes.clone();
        bin_first[16..20].copy_from_slice(b"BIN\0");
        assert!(e(&bin_first).contains("the first chunk is not JSON"));
        let mut bad_json = bytes.clone();
        bad_json[20] = b'!';
        assert!(e(&bad_json).contains("the JSON chunk is not valid glTF JSON"));
        assert!(e(b"glTF").contains("truncated"));
    }

    #[test]
    fn decoding_errors_name_the_field() {
        let base = square(4, Some(&[0, 1, 2]), json!([{ "mesh": 0 }, { "camera": 0 }]));
        let with_camera = |camera: Value| {
            let mut d = base.clone();
            d["cameras"] = json!([camera]);
            err(&d)
        };
        let e = with_camera(
            json!({ "type": "orthographic", "orthographic": { "xmag": 1, "ymag": 1, "znear": 0.1 } }),
        );
        assert!(e.contains("cameras[0].orthographic.zfar: missing field `zfar`"), "{e}");
        let e =
            with_camera(json!({ "type": "perspective", "perspective": { "yfov": "wide", "znear": 0.1 } }));
        assert!(e.contains("cameras[0].perspective.yfov: invalid type: string \"wide\""), "{e}");
        // Arrays of the wrong length are named, not their last element.
        let mut d = base.clone();
        d["nodes"][0]["rotation"] = json!([0, 0, 0]);
        let e = err(&d);
        assert!(e.contains("nodes[0].rotation: invalid length 3"), "{e}");
        d["nodes"][0]["rotation"] = json!([0, 0, 0, 1, 0]);
        let e = err(&d);
        assert!(e.contains("nodes[0].rotation: too many elements"), "{e}");
        // A camera whose type names an object it lacks is bad only where it is chosen (the gltf
        // crate's own accessor would panic on it).
        let mut d = base.clone();
        d["cameras"] = json!([{ "type": "orthographic", "perspective": { "yfov": 0.8, "znear": 0.1 } }]);
        let s = run(&d).unwrap();
        let e = s.camera(0).unwrap_err().to_string();
        assert!(e.contains("cameras[0].orthographic: missing"), "{e}");
        d["cameras"][0]["orthographic"] = json!({ "xmag": 1, "ymag": 1, "znear": 0.1, "zfar": 9 });
        let e = run(&d).unwrap().camera(0).unwrap_err().to_string();
        assert!(e.contains("cameras[0].perspective: a camera has one projection object"), "{e}");
        // An accessor without a bufferView reads as zeros: zero normals, which are replaced by
        // generated ones.
        let mut d = base.clone();
        d["cameras"] = json!([{ "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.1 } }]);
        d["meshes"][0]["primitives"][0]["attributes"]["NORMAL"] = json!(2);
        d["accessors"]
            .as_array_mut()
            .unwrap()
            .push(json!({ "componentType": 5126, "count": 4, "type": "VEC3" }));
        let s = run(&d).unwrap();
        assert!(s.mesh.vertices.iter().all(|v| v.normal == [0.0, 0.0, 1.0]), "{:?}", s.mesh.vertices);
        // A matrix's last row within 1e-6 of affine (exporters' rounding) is accepted.
        let mut d = base.clone();
        d["cameras"] = json!([{ "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.1 } }]);
        d["nodes"][0]["matrix"] = json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1.0000001]);
        run(&d).unwrap();
        // Keys with escapes and nested arrays are followed.
        let text = br#"{"a\"b": [1, {"c": [2, 3, {"d": x}]}]}"#;
        let col = text.iter().position(|&b| b == b'x').unwrap() + 1;
        assert_eq!(json_path_at(text, 1, col, false).as_deref(), Some("a\"b[1].c[2].d"));
        let text = br#"{"x\ny\u00e9": [{"v": "a\"b", "d": q}]}"#;
        let col = text.iter().position(|&b| b == b'q').unwrap() + 1;
        assert_eq!(json_path_at(text, 1, col, false).as_deref(), Some("x\ny\\u00e9[0].d"));
        assert_eq!(json_path_at(text, 2, 1, false), None);
    }

    #[test]
    fn hostile_documents_give_errors() {
        let base = square(4, Some(&[0, 1, 2]), json!([{ "mesh": 0 }]));
        let with = |f: &dyn Fn(&mut Value)| {
            let mut d = base.clone();
            f(&mut d);
            err(&d)
        };
        // Index out of range.
        let e = with(&|d| d["buffers"] = buffer(&[floats(&[0.0; 12]), vec![0, 0, 1, 0, 9, 0]].concat()).0);
        assert!(e.contains("meshes[0].primitives[0].indices: index 9"), "{e}");
        // A stride shorter than the element.
        let e = with(&|d| d["bufferViews"][0]["byteStride"] = json!(4));
        assert!(e.contains("byteStride 4 is smaller"), "{e}");
        // A view past its buffer, and offsets that overflow.
        let e = with(&|d| d["bufferViews"][0]["byteLength"] = json!(4000));
        assert!(e.contains("bufferViews[0] spans bytes 0..4000"), "{e}");
        let e = with(&|d| d["accessors"][0]["byteOffset"] = json!(u64::MAX / 2));
        assert!(e.contains("accessors[0]"), "{e}");
        let e = with(&|d| d["bufferViews"][0]["byteOffset"] = json!(u64::MAX - 10));
        assert!(e.contains("bufferViews[0]"), "{e}");
        // Not finite positions.
        let e = with(&|d| {
            d["buffers"] = buffer(&[floats(&[f32::NAN; 12]), vec![0, 0, 1, 0, 2, 0]].concat()).0;
        });
        assert!(e.contains("POSITION: vertex 0 is not finite"), "{e}");
        // A POSITION of the wrong type, and indices of the wrong type.
        let e = with(&|d| d["accessors"][0]["type"] = json!("VEC2"));
        assert!(e.contains("must be a VEC3 accessor"), "{e}");
        let e = with(&|d| d["accessors"][1]["componentType"] = json!(5126));
        assert!(e.contains("indices must be unsigned SCALAR"), "{e}");
        // A zero quaternion, and a transform that overflows.
        let e = with(&|d| d["nodes"][0]["rotation"] = json!([0.0, 0.0, 0.0, 0.0]));
        assert!(e.contains("nodes[0].rotation"), "{e}");
        let e = with(&|d| d["nodes"][0]["scale"] = json!([1e38, 1.0, 1.0]));
        assert!(e.contains("nodes[0]") && e.contains("2^62"), "{e}");
        // A matrix with TRS properties, and a projective matrix.
        let e = with(&|d| {
            d["nodes"][0]["matrix"] = json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);
            d["nodes"][0]["translation"] = json!([1, 0, 0]);
        });
        assert!(e.contains("nodes[0].matrix") && e.contains("not both"), "{e}");
        let e =
            with(&|d| d["nodes"][0]["matrix"] = json!([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 1]));
        assert!(e.contains("nodes[0].matrix: is not an affine transform"), "{e}");
        // TRIANGLES with a count that is not a multiple of 3: the remainder is left out and counted.
        let mut d = base.clone();
        d["buffers"] = buffer(&[floats(&[0.0; 12]), vec![0, 0, 1, 0, 2, 0, 3, 0]].concat()).0;
        d["accessors"][1]["count"] = json!(4);
        d["bufferViews"][1]["byteLength"] = json!(8);
        let s = run(&d).unwrap();
        assert_eq!((s.incomplete_triangles, s.mesh.triangle_count()), (1, 1));
        assert_eq!(run(&base).unwrap().incomplete_triangles, 0);
        // A stride on index data; a misaligned float accessor; integer positions.
        let e = with(&|d| d["bufferViews"][1]["byteStride"] = json!(4));
        assert!(e.contains("indices") && e.contains("index data must be tightly packed"), "{e}");
        let e = with(&|d| {
            d["accessors"][0]["byteOffset"] = json!(2);
            d["accessors"][0]["count"] = json!(3);
        });
        assert!(e.contains("accessors[0].byteOffset 2 is not a multiple of the 4-byte"), "{e}");
        let e = with(&|d| {
            d["accessors"][0]["componentType"] = json!(5123);
            d["accessors"][0]["normalized"] = json!(true);
        });
        assert!(e.contains("POSITION") && e.contains("KHR_mesh_quantization"), "{e}");
        // A node listed twice as a child.
        let e = with(&|d| {
            d["nodes"] = json!([{ "children": [1, 1] }, { "mesh": 0 }]);
            d["scenes"] = json!([{ "nodes": [0] }]);
        });
        assert!(e.contains("nodes[1]: the node is reached twice"), "{e}");
        // A NORMAL with another count.
        let e = with(&|d| {
            d["meshes"][0]["primitives"][0]["attributes"]["NORMAL"] = json!(2);
            let normals = json!({ "bufferView": 0, "componentType": 5126, "count": 2, "type": "VEC3" });
            d["accessors"].as_array_mut().unwrap().push(normals);
        });
        assert!(e.contains("NORMAL: has 2 elements but POSITION has 4"), "{e}");
        // Malformed percent-encoding and absolute paths in external buffer URIs.
        let e = with(&|d| d["buffers"][0]["uri"] = json!("%FF.bin"));
        assert!(e.contains("buffers[0].uri"), "{e}");
        let e = with(&|d| d["buffers"][0]["uri"] = json!("/etc/passwd"));
        assert!(e.contains("absolute path"), "{e}");
        // References the gltf crate's accessors would unwrap: caught by validation.
        let e = with(&|d| d["nodes"][0]["extensions"] = json!({ "KHR_lights_punctual": { "light": 0 } }));
        assert!(e.contains("nodes[0].extensions") && e.contains("light: index out of bounds"), "{e}");
        assert!(e.contains("KHR_lights_punctual") && !e.contains("khrLightsPunctual"), "{e}");
        let e = with(&|d| d["meshes"][0]["primitives"][0]["material"] = json!(5));
        assert!(e.contains("meshes[0].primitives[0].material") && e.contains("index out of bounds"), "{e}");
        let e = with(&|d| d["meshes"][0]["primitives"][0]["mode"] = json!(9));
        assert!(e.contains("meshes[0].primitives[0].mode") && e.contains("invalid value"), "{e}");
        let e = with(&|d| d["nodes"][0]["camera"] = json!(0));
        assert!(e.contains("nodes[0].camera"), "{e}");
        // A buffer without a URI in a .gltf.
        let e = with(&|d| d["buffers"] = json!([{ "byteLength": 60 }]));
        assert!(e.contains("buffers[0]: refers to the binary chunk"), "{e}");
        // glTF 1.0.
        let e = with(&|d| d["asset"]["version"] = json!("1.0"));
        assert!(e.contains("asset.version"), "{e}");
    }

    #[test]
    fn sizes_are_checked_before_reading() {
        let mut doc = square(4, None, json!([{ "mesh": 0 }]));
        doc["accessors"][0]["count"] = json!(MAX_VERTICES + 1);
        match run(&doc) {
            Err(Error::Limit { value, limit, .. }) => {
                assert_eq!((value, limit), (MAX_VERTICES as u64 + 1, MAX_VERTICES as u64))
            }
            other => panic!("{other:?}"),
        }
        // Instancing counts: a mesh of 2^23 + 1 triangles placed twice is too many, before any read.
        let mut doc = square(4, Some(&[0, 1, 2]), json!([{ "mesh": 0 }, { "mesh": 0 }]));
        doc["accessors"][1]["count"] = json!(3 * ((MAX_TRIANGLES as u64) / 2 + 1));
        match run(&doc) {
            Err(Error::Limit { what, .. }) => assert!(what.contains("triangle count"), "{what}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn bad_file_normals_are_replaced() {
        let mut bytes = floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        bytes.extend(floats(&[0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]));
        let (buffers, _) = buffer(&bytes);
        let doc = json!({
            "asset": { "version": "2.0" },
            "scenes": [{ "nodes": [0] }],
            "nodes": [{ "mesh": 0 }],
            "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0, "NORMAL": 1 } }] }],
            "accessors": [
                { "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3" },
                { "bufferView": 0, "byteOffset": 36, "componentType": 5126, "count": 3, "type": "VEC3" },
            ],
            "bufferViews": [{ "buffer": 0, "byteLength": 72 }],
            "buffers": buffers,
        });
        let s = run(&doc).unwrap();
        assert_eq!(s.generated_normals, 0);
        let n: Vec<_> = s.mesh.vertices.iter().map(|v| v.normal).collect();
        assert_eq!(n, vec![[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]);
    }
}
