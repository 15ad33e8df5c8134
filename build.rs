//! Compiles every shader in `glsl/` to SPIR-V with the `glslang` crate (no system shader compiler needed)
//! and writes `$OUT_DIR/shaders.rs`, which embeds the SPIR-V of every variant in the binary.
//!
//! A shader file may be compiled several times with different `#define`s; the variant table below names
//! each one. Every shader and every file it `#include`s is tracked with `rerun-if-changed`. A GLSL error
//! fails the build with `file:line: message`.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glslang::include::{IncludeHandler, IncludeResult, IncludeType};
use glslang::{
    Compiler, CompilerOptions, ShaderInput, ShaderMessage, ShaderSource, ShaderStage, SourceLanguage,
    SpirvVersion, Target, VulkanVersion,
};

/// One compiled variant: output name, source file (relative to `glsl/`) and its `#define`s.
struct Variant {
    name: String,
    file: &'static str,
    defines: Vec<(String, String)>,
}

fn variants() -> Vec<Variant> {
    let mut out = Vec::new();
    // The lighting kernel: precision x G-buffer source x output target. Everything that depends on the
    // scene (light counts, terms, attenuation form, material count) is a specialisation constant.
    for precision in ["f32", "f64", "f16"] {
        for input in ["buf", "buf16", "bufoct", "bufdepth", "img"] {
            for output in ["buf", "img"] {
                let mut defines = vec![
                    (format!("PRECISION_{}", precision.to_uppercase()), "1".to_string()),
                    (format!("GBUF_{}", input.to_uppercase()), "1".to_string()),
                    (format!("OUT_{}", output.to_uppercase()), "1".to_string()),
                ];
                defines.sort();
                out.push(Variant {
                    name: format!("shade.{precision}.{input}.{output}"),
                    file: "shade.comp",
                    defines: defines.clone(),
                });
                // Error-bounded tiled light culling (f32 only).
                if precision == "f32" {
                    let mut d = defines;
                    d.push(("CULL".to_string(), "1".to_string()));
                    out.push(Variant {
                        name: format!("shade.{precision}.{input}.{output}.cull"),
                        file: "shade.comp",
                        defines: d.clone(),
                    });
                    // ... with the culled lights' tail estimated (shared float atomics), and its
                    // per-supertile prepass (which writes no output, so one per input is enough).
                    d.push(("CULL_TAIL".to_string(), "1".to_string()));
                    out.push(Variant {
                        name: format!("shade.{precision}.{input}.{output}.cull.tail"),
                        file: "shade.comp",
                        defines: d.clone(),
                    });
                    if output == "buf" {
                        d.push(("TAIL_PREPASS".to_string(), "1".to_string()));
                        out.push(Variant {
                            name: format!("shade.{precision}.{input}.tailpre"),
                            file: "shade.comp",
                            defines: d,
                        });
                    }
                }
            }
        }
    }
    for (name, file) in [
        ("copy", "copy.comp"),
        ("baseline", "baseline.comp"),
        ("gbuffer.vert", "gbuffer.vert"),
        ("gbuffer.frag", "gbuffer.frag"),
        ("gouraud.vert", "gouraud.vert"),
        ("gouraud.frag", "gouraud.frag"),
    ] {
        out.push(Variant { name: name.to_string(), file, defines: Vec::new() });
    }
    out
}

/// Resolves `#include "x"` against the including file's folder, then `glsl/include/`, and records every
/// file it reads so that cargo reruns this script when one changes.
struct Includer {
    root: PathBuf,
    seen: BTreeSet<PathBuf>,
}

impl IncludeHandler for Includer {
    fn include(
        &mut self,
        _ty: IncludeType,
        header_name: &str,
        includer_name: &str,
        _include_depth: usize,
    ) -> Option<IncludeResult> {
        let includer_dir = self
            .root
            .join(includer_name)
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| self.root.clone());
        let candidates = [
            includer_dir.join(header_name),
            self.root.join(header_name),
            self.root.join("include").join(header_name),
        ];
        for path in candidates {
            if let Ok(data) = std::fs::read_to_string(&path) {
                let name = path.strip_prefix(&self.root).unwrap_or(&path).to_string_lossy().into_owned();
                self.seen.insert(path);
                return Some(IncludeResult { name, data });
            }
        }
        None
    }
}

fn stage_of(file: &str) -> ShaderStage {
    match Path::new(file).extension().and_then(|e| e.to_str()) {
        Some("vert") => ShaderStage::Vertex,
        Some("frag") => ShaderStage::Fragment,
        _ => ShaderStage::Compute,
    }
}

/// Rewrites glslang's `ERROR: 0:12: msg` (0 = the main file) and `ERROR: include/x.glsl:3: msg` into
/// `glsl/<file>:<line>: msg`.
fn format_log(log: &str, file: &str) -> String {
    let mut out = String::new();
    for line in log.lines() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let body = line.strip_prefix("ERROR: ").or_else(|| line.strip_prefix("WARNING: ")).unwrap_or(line);
        let body = match body.strip_prefix("0:") {
            Some(rest) => format!("glsl/{file}:{rest}"),
            None if body.contains(".glsl:") => format!("glsl/{body}"),
            None => body.to_string(),
        };
        let _ = writeln!(out, "  {body}");
    }
    out
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let root = manifest.join("glsl");
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=glsl");

    let compiler = Compiler::acquire().expect("glslang failed to initialise");
    let options = CompilerOptions {
        source_language: SourceLanguage::GLSL,
        target: Target::Vulkan { version: VulkanVersion::Vulkan1_2, spirv_version: SpirvVersion::SPIRV1_5 },
        version_profile: None,
        messages: ShaderMessage::DEFAULT | ShaderMessage::VULKAN_RULES | ShaderMessage::SPV_RULES,
    };

    let mut generated = String::from(
        "// Generated by build.rs: the SPIR-V of every shader variant, embedded in the binary.\n\n\
         /// Every compiled shader variant as (name, SPIR-V bytes).\n\
         pub static ALL: &[(&str, &[u8])] = &[\n",
    );
    let mut failures = Vec::new();
    let mut tracked = BTreeSet::new();
    for variant in variants() {
        let path = root.join(variant.file);
        tracked.insert(path.clone());
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) => {
                failures.push(format!("glsl/{}: cannot read: {e}", variant.file));
                continue;
            }
        };
        let source = ShaderSource::from(text);
        let defines: Vec<(&str, Option<&str>)> =
            variant.defines.iter().map(|(k, v)| (k.as_str(), Some(v.as_str()))).collect();
        let mut includer = Includer { root: root.clone(), seen: BTreeSet::new() };
        let result = (|| {
            let input = ShaderInput::new(
                &source,
                stage_of(variant.file),
                &options,
                Some(&defines),
                Some(&mut includer),
            )
            .map_err(|e| format!("{e}"))?;
            let shader = compiler.create_shader(input).map_err(|e| match e {
                glslang::error::GlslangError::ParseError(log) => format_log(&log.log, variant.file),
                other => format!("{other}"),
            })?;
            shader.compile().map_err(|e| format!("{e}"))
        })();
        tracked.extend(includer.seen.iter().cloned());
        match result {
            Ok(words) => {
                let file_name = format!("{}.spv", variant.name);
                let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
                std::fs::write(out_dir.join(&file_name), bytes).expect("cannot write SPIR-V to OUT_DIR");
                let _ = writeln!(
                    generated,
                    "    ({:?}, include_bytes!(concat!(env!(\"OUT_DIR\"), \"/{}\"))),",
                    variant.name, file_name
                );
            }
            Err(msg) => failures.push(format!(
                "glsl/{} (variant {}, defines {:?}):\n{}",
                variant.file, variant.name, variant.defines, msg
            )),
        }
    }
    generated.push_str("];\n");
    for path in &tracked {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    if let Ok(entries) = std::fs::read_dir(root.join("include")) {
        for entry in entries.flatten() {
            println!("cargo:rerun-if-changed={}", entry.path().display());
        }
    }
    if !failures.is_empty() {
        for f in &failures {
            eprintln!("error: GLSL compilation failed: {f}");
        }
        std::process::exit(1);
    }
    std::fs::write(out_dir.join("shaders.rs"), generated).expect("cannot write shaders.rs");
}
