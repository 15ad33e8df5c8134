//! Scene JSON: parsing with errors that name the file and the field (`lights[2].attenuation`).
//!
//! The schema is documented in the README. Unknown keys are errors, so a typo never silently falls back
//! to a default.

use glam::{DMat4, DVec3};
use serde_json::{Map, Value};

use super::{
    Attenuation, DirectionalLight, Light, Material, PointLight, Scene, Space, SpecularModel, SpotLight,
};
use crate::error::{Error, Result};

/// Largest scene JSON accepted (bytes), so a hostile file cannot exhaust memory.
pub const MAX_SCENE_BYTES: usize = 64 << 20;

/// Parses and validates scene JSON text. `file` names the source in errors.
pub fn parse_scene(text: &str, file: &str) -> Result<Scene> {
    if text.len() > MAX_SCENE_BYTES {
        return Err(Error::Limit {
            what: format!("{file}: the scene file size"),
            value: text.len() as u64,
            limit: MAX_SCENE_BYTES as u64,
            hint: String::new(),
        });
    }
    parse_scene_value(&parse_json(text, file)?, file)
}

/// Parses JSON text, skipping a leading UTF-8 byte-order mark (some editors write one). A key that
/// appears twice in one object is an error (JSON parsers differ on which one wins, so the file is
/// ambiguous), named by its path. One pass: the document is checked as its value is built.
fn parse_json(text: &str, file: &str) -> Result<Value> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut de = serde_json::Deserializer::from_str(text);
    let value = serde::de::DeserializeSeed::deserialize(UniqueKeys { at: None }, &mut de).and_then(|v| {
        de.end()?;
        Ok(v)
    });
    value.map_err(|e| {
        if let Some((field, rest)) = e.to_string().split_once('\u{1f}') {
            // A duplicate key: "<path>\u{1f}the key ..." followed by serde_json's position.
            return Error::input(file, field, rest.to_string());
        }
        let kind = if e.is_eof() { "truncated JSON" } else { "malformed JSON" };
        // serde_json's message ends with the position, which the line gives before it.
        let full = e.to_string();
        let position = format!(" at line {} column {}", e.line(), e.column());
        let message = full.strip_suffix(&position).unwrap_or(&full);
        // At the end of the input serde_json points at the last byte rather than past it: scan it all.
        // Otherwise the scan stops before the offending byte (`column` is 1-based, in bytes).
        let end = if e.is_eof() {
            text.len()
        } else {
            let line_start: usize =
                text.split_inclusive('\n').take(e.line().saturating_sub(1)).map(str::len).sum();
            (line_start + e.column().saturating_sub(1)).min(text.len())
        };
        let path = path_at(text, end);
        Error::input(file, path, format!("{kind} at line {} column {}: {message}", e.line(), e.column()))
    })
}

/// The path (`materials[0].kd[1]`) of the value being read where the JSON text's first `end` bytes
/// stop, for errors the parser reports only by position (a syntax error, a number out of range).
/// "file" at the top level. A scan of those bytes: strings are skipped with their escapes, and each
/// open object or array is one step of the path.
fn path_at(text: &str, end: usize) -> String {
    enum Frame {
        Object { key: Option<String>, value: bool },
        Array(usize),
    }
    let bytes = &text.as_bytes()[..end.min(text.len())];
    let mut stack: Vec<Frame> = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'{' => stack.push(Frame::Object { key: None, value: false }),
            b'[' => stack.push(Frame::Array(0)),
            b'}' | b']' => {
                stack.pop();
            }
            b':' => {
                if let Some(Frame::Object { value, .. }) = stack.last_mut() {
                    *value = true;
                }
            }
            b',' => match stack.last_mut() {
                Some(Frame::Object { key, value }) => (*key, *value) = (None, false),
                Some(Frame::Array(n)) => *n += 1,
                None => {}
            },
            b'"' => {
                let from = i + 1;
                i += 1;
                while i < bytes.len() && bytes[i] != b'"' {
                    i += if bytes[i] == b'\\' { 2 } else { 1 };
                }
                if let Some(Frame::Object { key, value: false }) = stack.last_mut() {
                    let to = i.min(bytes.len());
                    *key = Some(String::from_utf8_lossy(&bytes[from..to]).into_owned());
                }
            }
            _ => {}
        }
        i += 1;
    }
    let mut path = String::new();
    for frame in &stack {
        match frame {
            Frame::Object { key: Some(k), .. } => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
            }
            Frame::Object { key: None, .. } => break,
            Frame::Array(n) => path.push_str(&format!("[{n}]")),
        }
    }
    if path.is_empty() {
        "file".to_string()
    } else {
        path
    }
}

/// Where a value sits in the document: a chain on the stack, turned into a path (`lights[2].position`)
/// only when a duplicate key is found.
enum Step<'a> {
    Key(&'a str, Option<&'a Step<'a>>),
    Index(usize, Option<&'a Step<'a>>),
}

fn path_of(step: Option<&Step<'_>>) -> String {
    match step {
        None => "file".to_string(),
        Some(Step::Key(k, None)) => k.to_string(),
        Some(Step::Key(k, parent)) => format!("{}.{k}", path_of(*parent)),
        Some(Step::Index(i, None)) => format!("[{i}]"),
        Some(Step::Index(i, parent)) => format!("{}[{i}]", path_of(*parent)),
    }
}

/// Builds a JSON value and fails at the first object key that appears twice.
struct UniqueKeys<'a> {
    at: Option<&'a Step<'a>>,
}

impl<'de> serde::de::DeserializeSeed<'de> for UniqueKeys<'_> {
    type Value = Value;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> std::result::Result<Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> serde::de::Visitor<'de> for UniqueKeys<'_> {
    type Value = Value;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> std::result::Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i64<E>(self, v: i64) -> std::result::Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_u64<E>(self, v: u64) -> std::result::Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_f64<E>(self, v: f64) -> std::result::Result<Value, E> {
        Ok(Value::from(v))
    }
    fn visit_str<E>(self, v: &str) -> std::result::Result<Value, E> {
        Ok(Value::String(v.to_owned()))
    }
    fn visit_string<E>(self, v: String) -> std::result::Result<Value, E> {
        Ok(Value::String(v))
    }
    fn visit_unit<E>(self) -> std::result::Result<Value, E> {
        Ok(Value::Null)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<Value, A::Error> {
        let mut items = Vec::new();
        loop {
            let step = Step::Index(items.len(), self.at);
            match seq.next_element_seed(UniqueKeys { at: Some(&step) })? {
                Some(v) => items.push(v),
                None => return Ok(Value::Array(items)),
            }
        }
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> std::result::Result<Value, A::Error> {
        let mut object = serde_json::Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if object.contains_key(&key) {
                let at = path_of(self.at);
                return Err(serde::de::Error::custom(format!("{at}\u{1f}the key {key:?} appears twice")));
            }
            let step = Step::Key(&key, self.at);
            let value = map.next_value_seed(UniqueKeys { at: Some(&step) })?;
            object.insert(key, value);
        }
        Ok(Value::Object(object))
    }
}

/// Builds and validates a scene from an already parsed JSON value.
pub fn parse_scene_value(value: &Value, file: &str) -> Result<Scene> {
    let p = Parser { file };
    let root = p.object(value, "scene")?;
    p.allowed(root, "", &["eye", "ambient", "specular", "camera", "materials", "lights"])?;

    let camera = match root.get("camera") {
        Some(v) => Some(p.camera(v)?),
        None => None,
    };
    let eye = match (p.vec3(root, "", "eye")?, &camera) {
        (Some(e), _) => e,
        (None, Some(c)) => c.w_axis.truncate(),
        (None, None) => return Err(Error::input(file, "eye", "missing (give \"eye\" or \"camera\")")),
    };
    let ambient = p.vec3(root, "", "ambient")?.unwrap_or(DVec3::ZERO);
    let specular = match root.get("specular") {
        None => SpecularModel::Phong,
        Some(Value::String(s)) => match s.as_str() {
            "phong" => SpecularModel::Phong,
            "blinn-phong" | "blinn" => SpecularModel::BlinnPhong,
            other => {
                return Err(Error::input(
                    file,
                    "specular",
                    format!("unknown specular model {other:?} (expected \"phong\" or \"blinn-phong\")"),
                ))
            }
        },
        Some(_) => return Err(Error::input(file, "specular", "expected a string")),
    };

    let materials_value = root.get("materials").ok_or_else(|| Error::input(file, "materials", "missing"))?;
    let materials_array = p.array(materials_value, "materials")?;
    let mut materials = Vec::with_capacity(materials_array.len().min(super::MAX_MATERIALS + 1));
    for (i, m) in materials_array.iter().enumerate() {
        materials.push(p.material(m, &format!("materials[{i}]"))?);
    }

    let mut lights = Vec::new();
    if let Some(v) = root.get("lights") {
        let arr = p.array(v, "lights")?;
        if arr.len() > super::MAX_LIGHTS {
            return Err(Error::Limit {
                what: format!("{file}: lights: the light count"),
                value: arr.len() as u64,
                limit: super::MAX_LIGHTS as u64,
                hint: String::new(),
            });
        }
        lights.reserve(arr.len());
        for (i, l) in arr.iter().enumerate() {
            lights.push(p.light(l, &format!("lights[{i}]"))?);
        }
    }

    let scene = Scene { eye, ambient, specular, materials, lights, view_to_world: camera };
    scene.validate(file)?;
    Ok(scene)
}

/// A scene JSON laid over a loaded scene (`vkphong render --scene`): every key optional.
#[derive(Clone, Debug, Default)]
pub struct SceneOverlay {
    /// Replaces the eye (and, for view-space lights, a camera at it).
    pub eye: Option<glam::DVec3>,
    /// Replaces the camera's frame (camera-to-world, from `position`, `target` and `up`), and the eye
    /// with its position. Not together with `eye`.
    pub camera: Option<glam::DMat4>,
    /// Replaces the scene ambient intensity.
    pub ambient: Option<glam::DVec3>,
    /// Replaces the specular model.
    pub specular: Option<SpecularModel>,
    /// Material overrides: (name, fields present). Matched by name against the loaded materials.
    pub materials: Vec<(String, MaterialPatch)>,
    /// Lights to add (or to use instead, with `replace_lights`).
    pub lights: Vec<Light>,
    /// `"lights_mode": "replace"` drops the loaded lights; the default `"add"` keeps them.
    pub replace_lights: bool,
}

/// The fields a material override sets.
#[derive(Clone, Debug, Default)]
pub struct MaterialPatch {
    /// Ambient reflectance.
    pub ka: Option<glam::DVec3>,
    /// Diffuse reflectance.
    pub kd: Option<glam::DVec3>,
    /// Specular reflectance.
    pub ks: Option<glam::DVec3>,
    /// Shininess.
    pub shininess: Option<f64>,
}

/// Parses a scene overlay. Lights are validated like a scene's; material patches when applied.
pub fn parse_overlay(text: &str, file: &str) -> Result<SceneOverlay> {
    let value = parse_json(text, file)?;
    let p = Parser { file };
    let root = p.object(&value, "scene")?;
    p.allowed(root, "", &["eye", "camera", "ambient", "specular", "materials", "lights", "lights_mode"])?;
    let mut out = SceneOverlay {
        eye: p.vec3(root, "", "eye")?,
        camera: root.get("camera").map(|v| p.camera(v)).transpose()?,
        ambient: p.vec3(root, "", "ambient")?,
        ..Default::default()
    };
    if out.eye.is_some() && out.camera.is_some() {
        return Err(p.err("camera", "an override gives \"eye\" or \"camera\", not both"));
    }
    if let Some(s) = p.string(root, "", "specular")? {
        out.specular = Some(match s {
            "phong" => SpecularModel::Phong,
            "blinn-phong" | "blinn" => SpecularModel::BlinnPhong,
            other => {
                return Err(p.err(
                    "specular",
                    format!("unknown specular model {other:?} (expected \"phong\" or \"blinn-phong\")"),
                ))
            }
        });
    }
    out.replace_lights = match p.string(root, "", "lights_mode")? {
        None | Some("add") => false,
        Some("replace") => true,
        Some(other) => {
            return Err(p.err("lights_mode", format!("expected \"add\" or \"replace\", got {other:?}")))
        }
    };
    if let Some(v) = root.get("materials") {
        for (i, m) in p.array(v, "materials")?.iter().enumerate() {
            let path = format!("materials[{i}]");
            let obj = p.object(m, &path)?;
            p.allowed(obj, &path, &["name", "ka", "kd", "ks", "shininess"])?;
            let name = p.string(obj, &path, "name")?.ok_or_else(|| {
                p.err(join(&path, "name"), "an override needs the name of the material it replaces")
            })?;
            if let Some(j) = out.materials.iter().position(|(n, _)| n == name) {
                return Err(p.err(
                    join(&path, "name"),
                    format!("materials[{j}] already overrides {name:?}: give each material one override"),
                ));
            }
            out.materials.push((
                name.to_string(),
                MaterialPatch {
                    ka: p.vec3(obj, &path, "ka")?,
                    kd: p.vec3(obj, &path, "kd")?,
                    ks: p.vec3(obj, &path, "ks")?,
                    shininess: p.number(obj, &path, "shininess")?,
                },
            ));
        }
    }
    if let Some(v) = root.get("lights") {
        for (i, l) in p.array(v, "lights")?.iter().enumerate() {
            out.lights.push(p.light(l, &format!("lights[{i}]"))?);
        }
    }
    // Validate the lights with the scene rules.
    let probe = Scene { lights: out.lights.clone(), ..Scene::default() };
    probe.validate(file)?;
    Ok(out)
}

impl SceneOverlay {
    /// Applies the overlay to `scene`; `file` names the overlay in errors.
    pub fn apply(&self, scene: &mut Scene, file: &str) -> Result<()> {
        if let Some(e) = self.eye {
            scene.eye = e;
        }
        if let Some(c) = self.camera {
            scene.eye = c.w_axis.truncate();
            scene.view_to_world = Some(c);
        }
        if let Some(a) = self.ambient {
            scene.ambient = a;
        }
        if let Some(s) = self.specular {
            scene.specular = s;
        }
        for (i, (name, patch)) in self.materials.iter().enumerate() {
            let mut found = false;
            for m in scene.materials.iter_mut().filter(|m| m.name.as_deref() == Some(name.as_str())) {
                found = true;
                if let Some(v) = patch.ka {
                    m.ka = v;
                }
                if let Some(v) = patch.kd {
                    m.kd = v;
                }
                if let Some(v) = patch.ks {
                    m.ks = v;
                }
                if let Some(v) = patch.shininess {
                    m.shininess = v;
                }
            }
            if !found {
                let names: Vec<&str> = scene.materials.iter().filter_map(|m| m.name.as_deref()).collect();
                return Err(Error::input(
                    file,
                    format!("materials[{i}].name"),
                    format!("no material named {name:?} (the scene has: {})", names.join(", ")),
                ));
            }
        }
        if self.replace_lights {
            scene.lights.clear();
        }
        scene.lights.extend(self.lights.iter().cloned());
        scene.validate(file)
    }
}

fn with_range(mut v: Value, range: Option<f64>) -> Value {
    if let (Some(r), Some(o)) = (range, v.as_object_mut()) {
        o.insert("range".into(), serde_json::json!(r));
    }
    v
}

/// The scene as scene JSON (the schema `parse_scene` reads). View-space lights are written resolved
/// into world space, so the file reproduces the shading without the camera.
pub fn scene_to_json(scene: &Scene) -> Value {
    use serde_json::json;
    let r = scene.resolved();
    let v3 = |v: glam::DVec3| json!([v.x, v.y, v.z]);
    let att = |a: &crate::model::Attenuation| json!([a.a, a.b, a.c]);
    let materials: Vec<Value> = r
        .materials
        .iter()
        .map(|m| {
            let mut o = json!({"ka": v3(m.ka), "kd": v3(m.kd), "ks": v3(m.ks), "shininess": m.shininess});
            if let (Some(name), Some(obj)) = (&m.name, o.as_object_mut()) {
                obj.insert("name".into(), json!(name));
            }
            o
        })
        .collect();
    let lights: Vec<Value> = r
        .lights
        .iter()
        .map(|l| match l {
            Light::Point(p) => with_range(
                json!({"type": "point", "position": v3(p.position), "diffuse": v3(p.diffuse),
                "specular": v3(p.specular), "attenuation": att(&p.attenuation)}),
                p.range,
            ),
            Light::Directional(d) => json!({"type": "directional", "direction": v3(d.direction),
                "diffuse": v3(d.diffuse), "specular": v3(d.specular)}),
            Light::Spot(s) => with_range(
                json!({"type": "spot", "position": v3(s.position), "direction": v3(s.direction),
                "diffuse": v3(s.diffuse), "specular": v3(s.specular), "attenuation": att(&s.attenuation),
                "inner_cone_angle": s.inner_cone, "outer_cone_angle": s.outer_cone}),
                s.range,
            ),
            Light::Ambient(c) => json!({"type": "ambient", "color": v3(*c)}),
        })
        .collect();
    json!({
        "eye": v3(r.eye),
        "ambient": v3(r.ambient),
        "specular": r.specular.name(),
        "materials": materials,
        "lights": lights,
    })
}

struct Parser<'a> {
    file: &'a str,
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

impl Parser<'_> {
    fn err(&self, field: impl Into<String>, msg: impl Into<String>) -> Error {
        Error::input(self.file, field, msg)
    }

    fn object<'v>(&self, v: &'v Value, path: &str) -> Result<&'v Map<String, Value>> {
        v.as_object().ok_or_else(|| self.err(path, format!("expected an object, got {}", kind(v))))
    }

    fn array<'v>(&self, v: &'v Value, path: &str) -> Result<&'v Vec<Value>> {
        v.as_array().ok_or_else(|| self.err(path, format!("expected an array, got {}", kind(v))))
    }

    fn allowed(&self, m: &Map<String, Value>, path: &str, keys: &[&str]) -> Result<()> {
        for k in m.keys() {
            if !keys.contains(&k.as_str()) {
                return Err(
                    self.err(join(path, k), format!("unknown field (expected one of: {})", keys.join(", ")))
                );
            }
        }
        Ok(())
    }

    fn number(&self, m: &Map<String, Value>, path: &str, key: &str) -> Result<Option<f64>> {
        match m.get(key) {
            None => Ok(None),
            Some(Value::Number(n)) => n
                .as_f64()
                .filter(|x| x.is_finite())
                .map(Some)
                .ok_or_else(|| self.err(join(path, key), "expected a finite number")),
            Some(v) => Err(self.err(join(path, key), format!("expected a number, got {}", kind(v)))),
        }
    }

    fn numbers<const N: usize>(
        &self,
        m: &Map<String, Value>,
        path: &str,
        key: &str,
    ) -> Result<Option<[f64; N]>> {
        let Some(v) = m.get(key) else { return Ok(None) };
        let field = join(path, key);
        let arr = v
            .as_array()
            .ok_or_else(|| self.err(&field, format!("expected an array of {N} numbers, got {}", kind(v))))?;
        if arr.len() != N {
            return Err(self.err(&field, format!("expected {N} numbers, got {}", arr.len())));
        }
        let mut out = [0.0; N];
        for (i, x) in arr.iter().enumerate() {
            out[i] = x.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                self.err(format!("{field}[{i}]"), format!("expected a finite number, got {}", kind(x)))
            })?;
        }
        Ok(Some(out))
    }

    fn vec3(&self, m: &Map<String, Value>, path: &str, key: &str) -> Result<Option<DVec3>> {
        Ok(self.numbers::<3>(m, path, key)?.map(DVec3::from_array))
    }

    fn required_vec3(&self, m: &Map<String, Value>, path: &str, key: &str) -> Result<DVec3> {
        self.vec3(m, path, key)?.ok_or_else(|| self.err(join(path, key), "missing"))
    }

    fn string<'v>(&self, m: &'v Map<String, Value>, path: &str, key: &str) -> Result<Option<&'v str>> {
        match m.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s)),
            Some(v) => Err(self.err(join(path, key), format!("expected a string, got {}", kind(v)))),
        }
    }

    fn camera(&self, v: &Value) -> Result<DMat4> {
        let m = self.object(v, "camera")?;
        self.allowed(m, "camera", &["position", "target", "up"])?;
        let pos = self.required_vec3(m, "camera", "position")?;
        let target = self.required_vec3(m, "camera", "target")?;
        let up = self.vec3(m, "camera", "up")?.unwrap_or(DVec3::Z);
        let fwd = target - pos;
        if fwd.length_squared() == 0.0 {
            return Err(self.err("camera.target", "must differ from camera.position"));
        }
        if fwd.cross(up).length_squared() == 0.0 {
            return Err(self.err("camera.up", "must not be parallel to the view direction"));
        }
        // Camera looks along -Z in its own frame (the glTF convention).
        Ok(DMat4::look_at_rh(pos, target, up).inverse())
    }

    fn space(&self, m: &Map<String, Value>, path: &str) -> Result<Space> {
        match self.string(m, path, "space")? {
            None | Some("world") => Ok(Space::World),
            Some("view") => Ok(Space::View),
            Some(other) => Err(self.err(
                join(path, "space"),
                format!("unknown space {other:?} (expected \"world\" or \"view\")"),
            )),
        }
    }

    fn attenuation(&self, m: &Map<String, Value>, path: &str) -> Result<Attenuation> {
        Ok(match self.numbers::<3>(m, path, "attenuation")? {
            Some([a, b, c]) => Attenuation { a, b, c },
            None => Attenuation::NONE,
        })
    }

    fn material(&self, v: &Value, path: &str) -> Result<Material> {
        let m = self.object(v, path)?;
        self.allowed(m, path, &["name", "ka", "kd", "ks", "shininess"])?;
        Ok(Material {
            name: self.string(m, path, "name")?.map(str::to_string),
            ka: self.vec3(m, path, "ka")?.unwrap_or(DVec3::ZERO),
            kd: self.required_vec3(m, path, "kd")?,
            ks: self.vec3(m, path, "ks")?.unwrap_or(DVec3::ZERO),
            shininess: self.number(m, path, "shininess")?.unwrap_or(1.0),
        })
    }

    fn light(&self, v: &Value, path: &str) -> Result<Light> {
        let m = self.object(v, path)?;
        let ty = self.string(m, path, "type")?.ok_or_else(|| self.err(join(path, "type"), "missing"))?;
        let colors = |m: &Map<String, Value>| -> Result<(DVec3, DVec3)> {
            let diffuse = self.required_vec3(m, path, "diffuse")?;
            let specular = self.vec3(m, path, "specular")?.unwrap_or(diffuse);
            Ok((diffuse, specular))
        };
        match ty {
            "point" => {
                self.allowed(
                    m,
                    path,
                    &["type", "position", "diffuse", "specular", "attenuation", "range", "space"],
                )?;
                let (diffuse, specular) = colors(m)?;
                Ok(Light::Point(PointLight {
                    range: self.number(m, path, "range")?,
                    position: self.required_vec3(m, path, "position")?,
                    diffuse,
                    specular,
                    attenuation: self.attenuation(m, path)?,
                    space: self.space(m, path)?,
                }))
            }
            "directional" => {
                self.allowed(m, path, &["type", "direction", "diffuse", "specular", "space"])?;
                let (diffuse, specular) = colors(m)?;
                Ok(Light::Directional(DirectionalLight {
                    direction: self.required_vec3(m, path, "direction")?,
                    diffuse,
                    specular,
                    space: self.space(m, path)?,
                }))
            }
            "spot" => {
                self.allowed(
                    m,
                    path,
                    &[
                        "type",
                        "position",
                        "direction",
                        "diffuse",
                        "specular",
                        "attenuation",
                        "inner_cone_angle",
                        "range",
                        "outer_cone_angle",
                        "space",
                    ],
                )?;
                let (diffuse, specular) = colors(m)?;
                Ok(Light::Spot(SpotLight {
                    range: self.number(m, path, "range")?,
                    position: self.required_vec3(m, path, "position")?,
                    direction: self.required_vec3(m, path, "direction")?,
                    diffuse,
                    specular,
                    attenuation: self.attenuation(m, path)?,
                    inner_cone: self.number(m, path, "inner_cone_angle")?.unwrap_or(0.0),
                    outer_cone: self
                        .number(m, path, "outer_cone_angle")?
                        .unwrap_or(std::f64::consts::FRAC_PI_4),
                    space: self.space(m, path)?,
                }))
            }
            "ambient" => {
                self.allowed(m, path, &["type", "color"])?;
                Ok(Light::Ambient(self.required_vec3(m, path, "color")?))
            }
            other => Err(self.err(
                join(path, "type"),
                format!("unknown light type {other:?} (expected point, directional, spot or ambient)"),
            )),
        }
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"{"eye": [0, -15, 12], "ambient": [0.05, 0.05, 0.05], "specular": "phong",
   "materials": [{"ka": [0.1,0.1,0.1], "kd": [0.6,0.6,0.6], "ks": [0.3,0.3,0.3], "shininess": 32}],
   "lights": [{"type": "point", "position": [1,2,3], "diffuse": [1,0,0], "specular": [1,1,1], "attenuation": [0.02, 0.1, 1.0]},
              {"type": "directional", "direction": [0.3,0.5,-1], "diffuse": [0.3,0.3,0.3], "specular": [0.2,0.2,0.2]},
              {"type": "ambient", "color": [0.02,0.02,0.02]}]}"#;

    #[test]
    fn parses_the_readme_example() {
        let s = parse_scene(EXAMPLE, "s.json").unwrap();
        assert_eq!(s.eye, DVec3::new(0.0, -15.0, 12.0));
        assert_eq!(s.materials.len(), 1);
        assert_eq!(s.lights.len(), 3);
        assert_eq!(s.light_counts().point, 1);
        assert!((s.ambient_intensity() - DVec3::splat(0.07)).abs().max_element() < 1e-15);
    }

    fn err(text: &str) -> String {
        parse_scene(text, "bad.json").unwrap_err().to_string()
    }

    #[test]
    fn overlay_overrides_materials_by_name_and_adds_or_replaces_lights() {
        let mut s = parse_scene(EXAMPLE, "s.json").unwrap();
        s.materials[0].name = Some("grey".into());
        let o = parse_overlay(
            r#"{"materials": [{"name": "grey", "kd": [0.9, 0.1, 0.1], "shininess": 8}],
                "lights": [{"type": "point", "position": [0, 0, 5], "diffuse": [1, 1, 1], "range": 4, "space": "view"}]}"#,
            "o.json",
        )
        .unwrap();
        let mut added = s.clone();
        o.apply(&mut added, "o.json").unwrap();
        assert_eq!(added.materials[0].kd, glam::DVec3::new(0.9, 0.1, 0.1));
        assert_eq!(added.materials[0].shininess, 8.0);
        assert_eq!(added.materials[0].ks, s.materials[0].ks, "unset fields stay");
        assert_eq!(added.lights.len(), s.lights.len() + 1);
        let r = parse_overlay(
            r#"{"lights_mode": "replace", "lights": [{"type": "ambient", "color": [1, 1, 1]}]}"#,
            "r.json",
        )
        .unwrap();
        let mut replaced = s.clone();
        r.apply(&mut replaced, "r.json").unwrap();
        assert_eq!(replaced.lights.len(), 1);
        let bad = parse_overlay(r#"{"materials": [{"name": "gold", "kd": [1, 1, 0]}]}"#, "b.json").unwrap();
        let e = bad.apply(&mut s.clone(), "b.json").unwrap_err().to_string();
        assert!(e.contains("b.json: materials[0].name: no material named \"gold\""), "{e}");
        let e = parse_overlay(r#"{"lights_mode": "merge"}"#, "m.json").unwrap_err().to_string();
        assert!(e.contains("lights_mode"), "{e}");
        // A camera override (the scene schema's `camera`) sets the frame and the eye.
        let c = parse_overlay(
            r#"{"camera": {"position": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0]}}"#,
            "c.json",
        )
        .unwrap();
        let mut moved = s.clone();
        c.apply(&mut moved, "c.json").unwrap();
        assert_eq!(moved.eye, glam::DVec3::new(0.0, 0.0, 5.0));
        let frame = moved.view_to_world.expect("a camera frame");
        assert!((frame.z_axis.truncate() - glam::DVec3::Z).length() < 1e-12, "looks along -Z");
        let e = parse_overlay(
            r#"{"eye": [0, 0, 5], "camera": {"position": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0]}}"#,
            "c.json",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c.json: camera") && e.contains("not both"), "{e}");
        let e = parse_overlay(
            r#"{"materials": [{"name": "a", "kd": [1, 1, 1]}, {"name": "a", "ks": [1, 1, 1]}]}"#,
            "c.json",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("c.json: materials[1].name: materials[0] already overrides \"a\""), "{e}");
        let e = parse_overlay(r#"{"camera": {"position": [1, 1, 1], "target": [1, 1, 1]}}"#, "c.json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera.target"), "{e}");
    }

    #[test]
    fn scene_json_round_trips() {
        let s = parse_scene(EXAMPLE, "s.json").unwrap();
        let text = serde_json::to_string(&scene_to_json(&s)).unwrap();
        let back = parse_scene(&text, "back.json").unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn errors_name_file_and_field() {
        let e = err(&EXAMPLE.replace("\"attenuation\": [0.02, 0.1, 1.0]", "\"attenuation\": [0.02, 0.1]"));
        assert!(e.starts_with("bad.json: lights[0].attenuation: expected 3 numbers"), "{e}");
        let e = err(&EXAMPLE.replace("\"type\": \"point\"", "\"type\": \"area\""));
        assert!(e.contains("lights[0].type") && e.contains("area"), "{e}");
        let e = err(&EXAMPLE.replace("\"phong\"", "\"cook-torrance\""));
        assert!(e.contains("bad.json: specular: unknown specular model"), "{e}");
        let e = err(&EXAMPLE.replace("[0.3,0.5,-1]", "[0,0,0]"));
        assert!(e.contains("lights[1].direction") && e.contains("zero length"), "{e}");
        let e = err(&EXAMPLE.replace("\"shininess\": 32", "\"shininess\": -1"));
        assert!(e.contains("materials[0].shininess"), "{e}");
        let e = err(&EXAMPLE.replace("\"kd\": [0.6,0.6,0.6]", "\"kd\": [0.6,-0.6,0.6]"));
        assert!(e.contains("materials[0].kd") && e.contains("non-negative"), "{e}");
        parse_scene(&format!("\u{feff}{EXAMPLE}"), "bom.json").expect("a byte-order mark is skipped");
        let e = err(&EXAMPLE.replace("\"shininess\": 32", "\"shininess\": 32, \"shininess\": 8"));
        assert!(e.starts_with("bad.json: materials[0]: the key \"shininess\" appears twice"), "{e}");
        let e =
            err(&EXAMPLE
                .replace("\"specular\": \"phong\"", "\"specular\": \"phong\", \"specular\": \"phong\""));
        assert!(e.starts_with("bad.json: file: the key \"specular\" appears twice"), "{e}");
        let e = err(&EXAMPLE.replace("\"attenuation\"", "\"attenuaton\""));
        assert!(e.contains("lights[0].attenuaton: unknown field"), "{e}");
        let e = err(&EXAMPLE[..EXAMPLE.len() / 2]);
        assert!(e.contains("truncated JSON at line"), "{e}");
        // Errors the parser reports by position name the value being read too.
        let e = err(&EXAMPLE.replace("\"kd\": [0.6,0.6,0.6]", "\"kd\": [0.6,1e999,0.6]"));
        assert!(e.starts_with("bad.json: materials[0].kd[1]: malformed JSON at line "), "{e}");
        assert!(e.ends_with("number out of range"), "{e}");
        let e = err(&EXAMPLE.replace("\"shininess\": 32", "\"shininess\" 32"));
        assert!(e.starts_with("bad.json: materials[0].shininess: malformed JSON at line "), "{e}");
        let e = err(&EXAMPLE.replace("[1,2,3]", "[1,2,,3]"));
        assert!(e.starts_with("bad.json: lights[0].position[2]: malformed JSON"), "{e}");
        // Cut short: the path is where the text ends, whatever its last byte.
        for (text, path) in [
            ("{\"eye\": [0,0,5], \"materials\": [{\"kd\": [1,1,1]}", "materials[0]"),
            ("{\"eye\": [0,0,5],", "file"),
            ("{\"a\": [1, 2,", "a[2]"),
            ("{\"x\": {\"y\": 1}", "x"),
        ] {
            let e = err(text);
            assert!(e.starts_with(&format!("bad.json: {path}: truncated JSON")), "{text}: {e}");
        }
        let e = err("{\"eye\": [0, 0, 0]} x");
        assert!(
            e.starts_with("bad.json: file: malformed JSON at line 1 column 20: trailing characters"),
            "{e}"
        );
        assert_eq!(path_at("{\"a\\\"]\": {\"b\": [1, {\"c\": 2", 100), "a\\\"].b[1].c");
        let e = err("{\"eye\": [0,0,0], \"materials\": 3}");
        assert!(e.contains("materials: expected an array"), "{e}");
    }

    #[test]
    fn light_counts_past_the_limit_are_refused_naming_it() {
        let light = r#"{"type": "ambient", "color": [0, 0, 0]}"#;
        let lights = vec![light; crate::model::MAX_LIGHTS + 1].join(",");
        let text = format!(
            r#"{{"eye": [0, 0, 0], "materials": [{{"name": "m", "kd": [1, 1, 1]}}], "lights": [{lights}]}}"#
        );
        for e in [err(&text), parse_overlay(&text, "bad.json").unwrap_err().to_string()] {
            assert!(
                e.contains("bad.json: lights: the light count is 65537, above the limit of 65536"),
                "{e}"
            );
        }
    }
}
