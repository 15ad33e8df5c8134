//! The `vkphong` command line as a user runs it: shade and validate round trips, Blender pass names and
//! every kind of bad input (one clear line naming file and field, a non-zero exit, no output file).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ::exr::prelude::*;
use vkphong::gbuffer::GBuffer;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vkphong"));
    c.env("VKPHONG_VALIDATION", "1");
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

const SCENE: &str = r#"{"eye": [0, -15, 12], "ambient": [0.05, 0.05, 0.05], "specular": "phong",
 "materials": [{"ka": [0.1,0.1,0.1], "kd": [0.6,0.6,0.6], "ks": [0.3,0.3,0.3], "shininess": 32},
               {"ka": [0.1,0.0,0.0], "kd": [0.8,0.2,0.1], "ks": [0.5,0.5,0.5], "shininess": 96}],
 "lights": [{"type": "point", "position": [1,2,3], "diffuse": [1,0,0], "specular": [1,1,1], "attenuation": [0.02, 0.1, 1.0]},
            {"type": "directional", "direction": [0.3,0.5,-1], "diffuse": [0.3,0.3,0.3], "specular": [0.2,0.2,0.2]},
            {"type": "ambient", "color": [0.02,0.02,0.02]}]}"#;

fn gbuffer() -> GBuffer {
    let mut g = vkphong::synthetic::gbuffer(64, 36);
    for m in g.material.iter_mut() {
        *m %= 2;
    }
    g
}

fn write_inputs(dir: &Path) -> (PathBuf, PathBuf) {
    let gp = dir.join("g.exr");
    let sp = dir.join("scene.json");
    vkphong::io::exr::write_gbuffer(&gp, &gbuffer()).expect("write gbuffer");
    std::fs::write(&sp, SCENE).expect("write scene");
    (gp, sp)
}

fn run<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    bin().args(args).output().expect("run vkphong")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Skips (with a message) when there is no Vulkan device and VKPHONG_REQUIRE_GPU is not set.
fn have_gpu(test: &str) -> bool {
    common::device(test).is_some()
}

#[test]
fn shade_exr_round_trip_matches_the_reference() {
    if !have_gpu("cli_exr") {
        return;
    }
    let d = tmp("exr");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out.exr");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("background pixels"), "{stdout}");
    assert!(!stderr(&o).contains("validation"), "validation messages: {}", stderr(&o));
    let (w, h, px) = vkphong::io::exr::read_rgba(&out).expect("read output");
    assert_eq!((w, h), (64, 36));
    let scene = vkphong::model::parse_scene(SCENE, "s").expect("scene");
    let reference = vkphong::reference::shade(&gbuffer(), &scene).expect("reference");
    common::check_image("cli_exr", w, h, &px, &reference, 1.0 / 65536.0);
}

#[test]
fn shade_png_and_cpu_backend() {
    if !have_gpu("cli_png") {
        return;
    }
    let d = tmp("png");
    let (gp, sp) = write_inputs(&d);
    let gpu = d.join("gpu.png");
    let cpu = d.join("cpu.png");
    for (out, backend) in [(&gpu, "gpu"), (&cpu, "cpu")] {
        let o = run(&[
            "shade".as_ref(),
            "--gbuffer".as_ref(),
            gp.as_os_str(),
            "--scene".as_ref(),
            sp.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--backend".as_ref(),
            backend.as_ref(),
        ]);
        assert!(o.status.success(), "{backend}: {}", stderr(&o));
    }
    let (w, h, a) = vkphong::io::png::read(&gpu).expect("gpu png");
    let (_, _, b) = vkphong::io::png::read(&cpu).expect("cpu png");
    assert_eq!((w, h), (64, 36));
    let differing = a.chunks(4).zip(b.chunks(4)).filter(|(x, y)| x != y).count();
    let max = a.iter().zip(&b).map(|(x, y)| (*x as i32 - *y as i32).abs()).max().unwrap_or(0);
    assert!(max <= 1, "8-bit difference of {max}");
    assert!(differing as f64 <= 0.001 * (w * h) as f64 + 1.0, "{differing} pixels differ");
    // Background (top rows) is transparent; covered pixels opaque.
    assert_eq!(a[3], 0);
    assert_eq!(a[a.len() - 1], 255);
    // --encoding linear gives darker mid-tones than sRGB.
    let lin = d.join("lin.png");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        lin.as_os_str(),
        "--backend".as_ref(),
        "cpu".as_ref(),
        "--encoding".as_ref(),
        "linear".as_ref(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (_, _, l) = vkphong::io::png::read(&lin).expect("linear png");
    let sum = |v: &[u8]| v.iter().map(|&x| x as u64).sum::<u64>();
    assert!(sum(&l) < sum(&b));
}

#[test]
fn validate_passes_and_prints_json() {
    if !have_gpu("cli_validate") {
        return;
    }
    let d = tmp("validate");
    let (gp, sp) = write_inputs(&d);
    let o =
        run(&["validate".as_ref(), "--gbuffer".as_ref(), gp.as_os_str(), "--scene".as_ref(), sp.as_os_str()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("max error / max(|ref|, 1)") && out.contains("PASS"), "{out}");
    let o = run(&[
        "validate".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["pass"], true);
    assert!(v["stats"]["max_rel"].as_f64().expect("max_rel") <= 1.0 / 65536.0);
    assert_eq!(v["stats"]["non_finite"], 0);
    // An impossible tolerance fails with exit code 1.
    let o = run(&[
        "validate".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "--tolerance".as_ref(),
        "0".as_ref(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stdout));
    // The f64 kernel is checked at its own precision (it was compared after rounding to f32, about
    // 6e-8), so its documented bound of 1e-12 can be asked for.
    let o = run(&argv(&[
        &"validate",
        &"--gbuffer",
        &gp,
        &"--scene",
        &sp,
        &"--precision",
        &"f64",
        &"--tolerance",
        &"1e-12",
        &"--json",
    ]));
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let max_rel = v["stats"]["max_rel"].as_f64().expect("max_rel");
    assert!(max_rel < 1e-12, "f64 max rel {max_rel:e}");
}

/// One EXR layer to write: optional name, size and named f32 channels.
type TestLayer<'a> = (Option<&'a str>, (usize, usize), Vec<(&'a str, Vec<f32>)>);

fn write_exr(path: &Path, layers: Vec<TestLayer<'_>>) {
    write_exr_at(path, layers.into_iter().map(|l| (l, (0, 0))).collect());
}

/// As `write_exr`, each layer's data window starting at the given pixel.
fn write_exr_at(path: &Path, layers: Vec<(TestLayer<'_>, (i32, i32))>) {
    let layers: Vec<Layer<AnyChannels<FlatSamples>>> = layers
        .into_iter()
        .map(|((name, size, chans), at)| {
            let list = chans.into_iter().map(|(n, v)| AnyChannel::new(n, FlatSamples::F32(v))).collect();
            let attrs = LayerAttributes {
                layer_name: name.map(Text::from),
                layer_position: Vec2(at.0, at.1),
                ..Default::default()
            };
            Layer::new(size, attrs, Encoding::FAST_LOSSLESS, AnyChannels::sort(list))
        })
        .collect();
    Image::from_layers(ImageAttributes::new(IntegerBounds::from_dimensions((4, 4))), layers)
        .write()
        .to_file(path)
        .expect("write exr");
}

fn plain_channels(g: &GBuffer, m: Vec<f32>) -> Vec<(&'static str, Vec<f32>)> {
    let c = |v: &[[f32; 3]], k: usize| v.iter().map(|p| p[k]).collect::<Vec<f32>>();
    vec![
        ("P.X", c(&g.position, 0)),
        ("P.Y", c(&g.position, 1)),
        ("P.Z", c(&g.position, 2)),
        ("N.X", c(&g.normal, 0)),
        ("N.Y", c(&g.normal, 1)),
        ("N.Z", c(&g.normal, 2)),
        ("M", m),
    ]
}

fn small() -> GBuffer {
    let mut g = vkphong::synthetic::gbuffer(4, 4);
    g.material.iter_mut().for_each(|m| *m = 0);
    for i in 0..4 {
        g.normal[i] = [0.0, 0.0, 1.0];
        g.position[i] = [i as f32, 0.0, 0.0];
    }
    g
}

#[test]
fn blender_pass_names_shade_like_the_plain_names() {
    if !have_gpu("cli_blender") {
        return;
    }
    let d = tmp("blender");
    let g = small();
    let c = |v: &[[f32; 3]], k: usize| v.iter().map(|p| p[k]).collect::<Vec<f32>>();
    let blender = d.join("blender.exr");
    write_exr(
        &blender,
        vec![(
            None,
            (4, 4),
            vec![
                ("ViewLayer.Combined.R", vec![0.5; 16]),
                ("ViewLayer.Position.X", c(&g.position, 0)),
                ("ViewLayer.Position.Y", c(&g.position, 1)),
                ("ViewLayer.Position.Z", c(&g.position, 2)),
                ("ViewLayer.Normal.X", c(&g.normal, 0)),
                ("ViewLayer.Normal.Y", c(&g.normal, 1)),
                ("ViewLayer.Normal.Z", c(&g.normal, 2)),
                ("ViewLayer.IndexMA.X", vec![1.0; 16]),
            ],
        )],
    );
    let read = vkphong::io::exr::read_gbuffer(&blender).expect("read blender names");
    assert_eq!(read.position, g.position);
    assert_eq!(read.normal, g.normal);
    assert!(read.material.iter().all(|&m| m == 1));
    // A multi-part file whose named parts hold the plain channels (every part of a multi-part file
    // has a name) reads as the plain file does; the same plain channel in two parts is refused.
    let parts = d.join("parts.exr");
    let all = plain_channels(&g, vec![1.0; 16]);
    let (pos, rest): (Vec<_>, Vec<_>) = all.into_iter().partition(|(n, _)| n.starts_with("P."));
    let (nrm, mat): (Vec<_>, Vec<_>) = rest.into_iter().partition(|(n, _)| n.starts_with("N."));
    write_exr(
        &parts,
        vec![
            (Some("geometry"), (4, 4), pos.clone()),
            (Some("normals"), (4, 4), nrm),
            (Some("material"), (4, 4), mat),
        ],
    );
    let read = vkphong::io::exr::read_gbuffer(&parts).expect("read named parts");
    assert_eq!((read.position, read.normal), (g.position.clone(), g.normal.clone()));
    assert!(read.material.iter().all(|&m| m == 1));
    let twice = d.join("twice.exr");
    write_exr(&twice, vec![(Some("a"), (4, 4), pos.clone()), (Some("b"), (4, 4), pos)]);
    let e = vkphong::io::exr::read_gbuffer(&twice).unwrap_err().to_string();
    assert!(e.contains("twice.exr") && e.contains("P.X") && e.contains("two parts"), "{e}");
    let plain = d.join("plain.exr");
    write_exr(&plain, vec![(None, (4, 4), plain_channels(&g, vec![1.0; 16]))]);
    let sp = d.join("scene.json");
    std::fs::write(&sp, SCENE).expect("scene");
    let (a, b) = (d.join("a.exr"), d.join("b.exr"));
    for (inp, out) in [(&blender, &a), (&plain, &b)] {
        let o = run(&[
            "shade".as_ref(),
            "--gbuffer".as_ref(),
            inp.as_os_str(),
            "--scene".as_ref(),
            sp.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (_, _, pa) = vkphong::io::exr::read_rgba(&a).expect("a");
    let (_, _, pb) = vkphong::io::exr::read_rgba(&b).expect("b");
    assert_eq!(pa, pb);
}

/// Runs `shade` and expects failure with one stderr line containing every needle, and no output file.
fn expect_bad(name: &str, gbuffer: &Path, scene: &Path, needles: &[&str]) {
    let out = gbuffer.with_file_name(format!("{name}-out.png"));
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gbuffer.as_os_str(),
        "--scene".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--backend".as_ref(),
        "cpu".as_ref(),
    ]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{name}: expected failure, got success");
    assert_eq!(err.trim().lines().count(), 1, "{name}: expected one line, got:\n{err}");
    for n in needles {
        assert!(err.contains(n), "{name}: {err:?} does not mention {n:?}");
    }
    assert!(!err.contains("panicked"), "{name}: {err}");
    assert!(!out.exists(), "{name}: an output file was left behind");
    let leftovers: Vec<_> = std::fs::read_dir(out.parent().expect("dir"))
        .expect("dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{name}: temporary files left: {leftovers:?}");
}

#[test]
fn bad_gbuffer_files_are_reported() {
    let d = tmp("bad-gbuffer");
    let (gp, sp) = write_inputs(&d);
    expect_bad("missing", &d.join("nope.exr"), &sp, &["nope.exr"]);
    let junk = d.join("junk.exr");
    std::fs::write(&junk, b"this is not an exr file at all").expect("junk");
    expect_bad("malformed", &junk, &sp, &["junk.exr", "OpenEXR"]);
    let bytes = std::fs::read(&gp).expect("g");
    let cut = d.join("cut.exr");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("cut");
    expect_bad("truncated", &cut, &sp, &["cut.exr: file: truncated or corrupt OpenEXR file"]);
    let folder = d.join("folder.exr");
    std::fs::create_dir_all(&folder).expect("folder");
    expect_bad("folder", &folder, &sp, &["folder.exr: file: is a folder, not a file"]);
    let g = small();
    let no_n = d.join("no-normals.exr");
    let mut chans = plain_channels(&g, vec![0.0; 16]);
    chans.retain(|(n, _)| !n.starts_with('N'));
    write_exr(&no_n, vec![(None, (4, 4), chans)]);
    expect_bad("missing channels", &no_n, &sp, &["no-normals.exr: N: missing channels N.X, N.Y, N.Z"]);
    let no_nz = d.join("no-nz.exr");
    let mut chans = plain_channels(&g, vec![0.0; 16]);
    chans.retain(|(n, _)| *n != "N.Z");
    write_exr(&no_nz, vec![(None, (4, 4), chans)]);
    expect_bad("missing N.Z", &no_nz, &sp, &["no-nz.exr: N: missing channel N.Z (the file has N.X, N.Y)"]);
    // Parts of one size whose data windows start at different pixels cover different pixels.
    let offset = d.join("offset.exr");
    let c = |v: &[[f32; 3]], k: usize| v.iter().map(|p| p[k]).collect::<Vec<f32>>();
    let pass = |name: &'static [&'static str; 3], v: &[[f32; 3]]| -> Vec<(&'static str, Vec<f32>)> {
        (0..3).map(|k| (name[k], c(v, k))).collect()
    };
    let position =
        pass(&["ViewLayer.Position.X", "ViewLayer.Position.Y", "ViewLayer.Position.Z"], &g.position);
    let normal = pass(&["ViewLayer.Normal.X", "ViewLayer.Normal.Y", "ViewLayer.Normal.Z"], &g.normal);
    write_exr_at(
        &offset,
        vec![((Some("a"), (4, 4), position), (0, 0)), ((Some("b"), (4, 4), normal), (8, 8))],
    );
    expect_bad("offset windows", &offset, &sp, &["offset.exr", "data window starts at pixel (8, 8)"]);
    let mism = d.join("mismatch.exr");
    write_exr(
        &mism,
        vec![
            (
                Some("a"),
                (4, 4),
                vec![
                    ("ViewLayer.Position.X", c(&g.position, 0)),
                    ("ViewLayer.Position.Y", c(&g.position, 1)),
                    ("ViewLayer.Position.Z", c(&g.position, 2)),
                ],
            ),
            (
                Some("b"),
                (2, 2),
                vec![
                    ("ViewLayer.Normal.X", vec![0.0; 4]),
                    ("ViewLayer.Normal.Y", vec![0.0; 4]),
                    ("ViewLayer.Normal.Z", vec![1.0; 4]),
                ],
            ),
        ],
    );
    expect_bad("mismatched sizes", &mism, &sp, &["mismatch.exr", "mismatched channel sizes"]);
    // Two G-buffers in one file are ambiguous: refused, naming both, rather than one picked silently.
    let blender = |layer: &str| -> Vec<(String, Vec<f32>)> {
        [("Position", &g.position), ("Normal", &g.normal)]
            .into_iter()
            .flat_map(|(pass, v)| {
                (0..3).map(move |k| (format!("{layer}.{pass}.{}", ["X", "Y", "Z"][k]), c(v, k)))
            })
            .collect()
    };
    let two = d.join("two-layers.exr");
    let mut chans = blender("Day");
    chans.extend(blender("Night"));
    let named: Vec<(&str, Vec<f32>)> = chans.iter().map(|(n, v)| (n.as_str(), v.clone())).collect();
    write_exr(&two, vec![(None, (4, 4), named)]);
    expect_bad("two layers", &two, &sp, &["two-layers.exr", "Day.Position.X/Y/Z", "Night.Position.X/Y/Z"]);
    let both = d.join("both-names.exr");
    let mut chans = blender("ViewLayer");
    chans.extend(plain_channels(&g, vec![0.0; 16]).into_iter().map(|(n, v)| (n.to_string(), v)));
    let named: Vec<(&str, Vec<f32>)> = chans.iter().map(|(n, v)| (n.as_str(), v.clone())).collect();
    write_exr(&both, vec![(None, (4, 4), named)]);
    expect_bad(
        "plain and Blender names",
        &both,
        &sp,
        &["both-names.exr", "P.X/Y/Z", "ViewLayer.Position.X/Y/Z"],
    );
    for (name, value, needle) in [
        ("negative", -1.0f32, "non-negative integer"),
        ("fractional", 0.5, "fractional"),
        ("past", 7.0, "past the scene's table"),
    ] {
        let p = d.join(format!("m-{name}.exr"));
        let mut m = vec![0.0f32; 16];
        m[5] = value;
        write_exr(&p, vec![(None, (4, 4), plain_channels(&g, m))]);
        expect_bad(name, &p, &sp, &[&format!("m-{name}.exr"), ": M: pixel (1, 1)", needle]);
    }
}

#[test]
fn bad_scene_files_are_reported() {
    let d = tmp("bad-scene");
    let (gp, _) = write_inputs(&d);
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("malformed", "{\"eye\": [0,0,".to_string(), vec!["truncated JSON"]),
        (
            "negative colour",
            SCENE.replace("\"kd\": [0.6,0.6,0.6]", "\"kd\": [0.6,-0.6,0.6]"),
            vec!["materials[0].kd", "non-negative"],
        ),
        (
            "huge number",
            SCENE.replace("\"kd\": [0.6,0.6,0.6]", "\"kd\": [0.6,1e999,0.6]"),
            vec!["materials[0].kd[1]: malformed JSON at line", "number out of range"],
        ),
        (
            "negative shininess",
            SCENE.replace("\"shininess\": 32", "\"shininess\": -2"),
            vec!["materials[0].shininess"],
        ),
        (
            "negative attenuation",
            SCENE.replace("[0.02, 0.1, 1.0]", "[0.02, -0.1, 1.0]"),
            vec!["lights[0].attenuation", "coefficient b"],
        ),
        (
            "zero attenuation",
            SCENE.replace("[0.02, 0.1, 1.0]", "[0, 0, 0]"),
            vec!["lights[0].attenuation", "all be zero"],
        ),
        (
            "zero direction",
            SCENE.replace("[0.3,0.5,-1]", "[0,0,0]"),
            vec!["lights[1].direction", "zero length"],
        ),
        (
            "unknown type",
            SCENE.replace("\"type\": \"directional\"", "\"type\": \"area\""),
            vec!["lights[1].type", "unknown light type"],
        ),
        (
            "unknown model",
            SCENE.replace("\"specular\": \"phong\"", "\"specular\": \"ward\""),
            vec!["specular", "unknown specular model"],
        ),
        (
            "shininess beyond f32",
            SCENE.replace("\"shininess\": 32", "\"shininess\": 1e300"),
            vec!["materials[0].shininess", "f32 range", "1e300"],
        ),
        (
            "attenuation below f32",
            SCENE.replace("[0.02, 0.1, 1.0]", "[0, 0, 1e-40]"),
            vec!["lights[0].attenuation", "coefficient c", "1e-40"],
        ),
    ];
    for (name, text, needles) in cases {
        let sp = d.join(format!("{}.json", name.replace(' ', "-")));
        std::fs::write(&sp, text).expect("scene");
        let mut all = vec![sp.file_name().and_then(|n| n.to_str()).expect("name")];
        all.extend(needles);
        expect_bad(name, &gp, &sp, &all);
    }
    expect_bad("missing scene", &gp, &d.join("absent.json"), &["absent.json"]);
    // A device never ends: refused, not read until memory runs out.
    #[cfg(unix)]
    expect_bad("scene on a device", &gp, Path::new("/dev/zero"), &["/dev/zero", "is a device"]);
}

/// A command line from strings and paths alike.
fn argv(parts: &[&dyn AsRef<std::ffi::OsStr>]) -> Vec<std::ffi::OsString> {
    parts.iter().map(|p| p.as_ref().to_owned()).collect()
}

/// Runs vkphong and expects exit 1 with one stderr line containing every needle (no usage dump, no
/// panic), and none of `outputs` written.
fn expect_refused<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(
    args: &[S],
    needles: &[&str],
    outputs: &[&Path],
) {
    let o = run(args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{args:?}: expected exit 1, got {:?}: {err}", o.status.code());
    // `render` prints its stages ("vkphong: [  1.2 s] ...") once it has taken a second, which a busy
    // machine can reach before the error; the error itself is one line.
    let lines = err.trim().lines().filter(|l| !l.starts_with("vkphong: [")).count();
    assert_eq!(lines, 1, "{args:?}: expected one line, got:\n{err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: {err:?} does not mention {n:?}");
    }
    assert!(!err.contains("panicked"), "{err}");
    for out in outputs {
        assert!(!out.exists(), "{args:?}: {} was written", out.display());
    }
}

#[test]
fn an_output_that_is_an_input_is_refused_and_the_input_kept() {
    let d = tmp("same-file");
    let (gp, sp) = write_inputs(&d);
    let before = std::fs::read(&gp).expect("g");
    let link = d.join("link.exr");
    std::fs::hard_link(&gp, &link).expect("hard link");
    for out in [&gp, &link] {
        for backend in ["gpu", "cpu"] {
            let o = run(&argv(&[
                &"shade",
                &"--gbuffer",
                &gp,
                &"--scene",
                &sp,
                &"-o",
                out,
                &"--backend",
                &backend,
            ]));
            assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
            assert!(stderr(&o).contains("same file as the --gbuffer input"), "{}", stderr(&o));
        }
    }
    assert_eq!(std::fs::read(&gp).expect("g"), before, "the G-buffer was changed");
}

#[test]
fn bad_options_are_one_line_with_exit_1() {
    let d = tmp("bad-options");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out.png");
    let shade = |extra: &[&str]| {
        let mut v = argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &sp, &"-o", &out]);
        v.extend(extra.iter().map(std::ffi::OsString::from));
        v
    };
    let (x, k, overlay) = (d.join("x.exr"), d.join("k.exr"), d.join("k.scene.json"));
    let cases: Vec<(Vec<std::ffi::OsString>, Vec<&str>)> = vec![
        (shade(&["--cull-tail"]), vec!["--cull-tail", "--cull-epsilon"]),
        (shade(&["--backend", "cpu", "--precision", "f16"]), vec!["--backend cpu", "--precision"]),
        (shade(&["--backend", "cpu", "--cull-epsilon", "1/1024"]), vec!["--backend cpu"]),
        (shade(&["--backend", "cpu", "--light-data", "baked"]), vec!["--backend cpu", "--light-data"]),
        (shade(&["--light-data", "sometimes"]), vec!["--light-data", "sometimes"]),
        (shade(&["--light-data", "baked", "--precision", "f64"]), vec!["--light-data baked", "f32"]),
        (shade(&["--material-data", "baked", "--precision", "f16"]), vec!["--material-data baked", "f32"]),
        (shade(&["--backend", "cpu", "--material-data", "table"]), vec!["--backend cpu", "--material-data"]),
        (shade(&["--material-data", "uniform"]), vec!["--material-data", "uniform"]),
        (
            shade(&["--light-data", "baked", "--cull-epsilon", "1/1024"]),
            vec!["--light-data baked", "--cull-epsilon"],
        ),
        (shade(&["--encoding", "gamma"]), vec!["--encoding", "gamma"]),
        (shade(&["--backend", "cpu", "--device", "0"]), vec!["--backend cpu", "--device"]),
        (shade(&["--backend", "cpu", "--explain"]), vec!["--backend cpu", "--explain"]),
        (
            argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &sp, &"-o", &x, &"--encoding", &"linear"]),
            vec!["--encoding", ".png output only"],
        ),
        (shade(&["--device", "-1"]), vec!["-1"]),
        (shade(&["--device", "--explain"]), vec!["--device"]),
        (
            argv(&[&"validate", &"--gbuffer", &gp, &"--scene", &sp, &"--tolerance", &"-1"]),
            vec!["--tolerance", "-1", ">= 0"],
        ),
        (shade(&["--gbuffer-encoding", "depth-oct"]), vec!["depth-oct", "view-projection"]),
        (argv(&[&"shade", &"--gbuffer", &gp]), vec!["--scene", "--output"]),
        (
            argv(&[&"validate", &"--gbuffer", &gp, &"--scene", &sp, &"--tolerance=-1"]),
            vec!["--tolerance", "-1"],
        ),
        (
            argv(&[&"validate", &"--gbuffer", &gp, &"--scene", &sp, &"--tolerance", &"nan"]),
            vec!["--tolerance", "nan"],
        ),
        (argv(&[&"bench", &"--repeat", &"0"]), vec!["--repeat", "at least 1"]),
        (argv(&[&"tradeoff", &"--gbuffer", &gp, &"--scene", &sp, &"--size", &"0x0"]), vec!["--size"]),
        (argv(&[&"render", &"--width", &"0", &"-o", &out]), vec!["--width"]),
        (argv(&[&"render", &"--exposure=-1", &"-o", &out]), vec!["--exposure"]),
        (
            argv(&[&"render", &"-o", &out, &"--dump-gbuffer", &d.join("g.png")]),
            vec!["--dump-gbuffer", ".exr"],
        ),
        (argv(&[&"render", &"-o", &x, &"--dump-gbuffer", &x]), vec!["x.exr", "same file as the -o output"]),
        (
            argv(&[&"render", &"-o", &x, &"--dump-gbuffer", &d.join(".").join("x.exr")]),
            vec!["x.exr", "same file as the -o output"],
        ),
        (
            argv(&[&"render", &"--shading", &"gouraud", &"-o", &out, &"--dump-gbuffer", &k]),
            vec!["--dump-gbuffer", "Gouraud"],
        ),
        (vec![], vec!["no command given"]),
        (
            argv(&[&"render", &"-o", &out, &"--scene", &overlay, &"--dump-gbuffer", &k]),
            vec!["k.scene.json", "same file as the --scene input"],
        ),
    ];
    // Limits name the option or key behind them.
    let many = d.join("many.json");
    let material = r#"{"ka": [0.1, 0.1, 0.1], "kd": [0.5, 0.5, 0.5], "ks": [0.2, 0.2, 0.2], "shininess": 8}"#;
    let materials = vec![material; 513].join(",");
    std::fs::write(&many, format!(r#"{{"eye": [0, 0, 5], "materials": [{materials}]}}"#)).expect("many");
    let more = vec![
        (
            argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &many, &"-o", &out, &"--precision", &"f64"]),
            vec!["many.json", "materials", "--precision f64", "512"],
        ),
        (shade(&["--cull-epsilon", "0.01", "--precision", "f64"]), vec!["--cull-epsilon", "--precision f32"]),
        (
            argv(&[&"render", &"--width", &"100000", &"--height", &"1", &"-o", &out]),
            vec!["--width 100000", "16384"],
        ),
        (argv(&[&"bench", &"--render", &"--size", &"16385x1"]), vec!["--size 16385x1", "16384"]),
        (argv(&[&"bench", &"--device", &""]), vec!["--device", "index or a name substring"]),
        // Options the built-in scene would ignore, and a size given once in the message.
        (argv(&[&"render", &"--camera", &"0", &"-o", &out]), vec!["--camera", "built-in scene"]),
        (argv(&[&"render", &"--exposure", &"2", &"-o", &out]), vec!["--exposure", "built-in scene"]),
        (argv(&[&"bench", &"--size", &"0x0"]), vec!["--size: 0x0 is empty"]),
        // The render bench has its own scene and kernel: options it would ignore are refused.
        (argv(&[&"bench", &"--render", &"--lights", &"200"]), vec!["--render", "--lights"]),
        (argv(&[&"bench", &"--render", &"--precision", &"f64"]), vec!["--render", "--precision"]),
        (argv(&[&"bench", &"--render", &"--cull-epsilon", &"1"]), vec!["--render", "--cull-epsilon"]),
    ];
    std::fs::write(&overlay, "{}").expect("overlay");
    for (args, needles) in cases.into_iter().chain(more) {
        expect_refused(&args, &needles, &[&out, &x, &d.join("g.png"), &k]);
    }
    assert_eq!(std::fs::read_to_string(&overlay).expect("overlay"), "{}");
    // tradeoff makes (or fails to make) its folder before the long run.
    let file = d.join("afile");
    std::fs::write(&file, "x").expect("file");
    let sub = file.join("sub");
    expect_refused(&argv(&[&"tradeoff", &"--size", &"64x36", &"--out", &sub]), &["--out", "afile"], &[]);
    // A tradeoff that fails after making its folders removes them again.
    let bad = d.join("bad.json");
    std::fs::write(&bad, "{").expect("bad scene");
    let made = d.join("made");
    let deep = made.join("a").join("b");
    let args = argv(&[&"tradeoff", &"--gbuffer", &gp, &"--scene", &bad, &"--out", &deep]);
    expect_refused(&args, &["bad.json", "truncated JSON"], &[&made]);
    // Light counts past the scene limit are refused before the scene is built (not an out-of-memory
    // abort), naming the options.
    let huge = "100000000000";
    expect_refused(&argv(&[&"bench", &"--size", &"16x16", &"--lights", &huge]), &["--lights", "65536"], &[]);
    expect_refused(&argv(&[&"bench", &"--directional", &huge]), &["--directional", "65536"], &[]);
    expect_refused(&argv(&[&"tradeoff", &"--lights", &huge, &"--out", &made]), &["--lights"], &[&made]);
}

#[test]
fn material_data_is_explained_and_a_table_too_large_to_bake_is_refused() {
    if !have_gpu("cli_material_data") {
        return;
    }
    let d = tmp("material-data");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out.png");
    let shade = |scene: &Path, extra: &[&str]| {
        let mut v = argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &scene, &"-o", &out, &"--explain"]);
        v.extend(extra.iter().map(std::ffi::OsString::from));
        run(&v)
    };
    // The test scene's two materials (shininess 32 and 96) are baked. With its two lights (one point,
    // one directional: few enough for one light's dependency chain to decide) the power is squared;
    // with a third light squaring up to 96 would cost more operations than exp2/log2, and with 96
    // replaced by 16 fewer. A fraction is never squared.
    let third = r#""lights": [{"type": "directional", "direction": [0, 0, -1], "diffuse": [0.1, 0.1, 0.1]},"#;
    let three = d.join("three.json");
    std::fs::write(&three, SCENE.replacen(r#""lights": ["#, third, 1)).expect("scene");
    let three_small = d.join("three-small.json");
    let text = SCENE.replacen(r#""lights": ["#, third, 1).replace(r#""shininess": 96"#, r#""shininess": 16"#);
    std::fs::write(&three_small, text).expect("scene");
    let fraction = d.join("fraction.json");
    std::fs::write(&fraction, SCENE.replace(r#""shininess": 96"#, r#""shininess": 96.5"#)).expect("scene");
    for extra in [&[][..], &["--material-data", "baked"][..]] {
        let o = shade(&sp, extra);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        assert!(text.contains("materials: 2 baked into the pipeline"), "{text}");
        assert!(text.contains("specular power: by repeated squaring") && text.contains("32, 96"), "{text}");
        assert!(text.contains("shininess 32, 96: integers below 512; with at most 2 lights"), "{text}");
        for exp2 in [&three, &fraction] {
            let o = shade(exp2, extra);
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
            assert!(text.contains("specular power: exp2/log2 (with "), "{text}");
        }
        let o = shade(&three_small, extra);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        assert!(text.contains("specular power: by repeated squaring") && text.contains("32, 16"), "{text}");
        assert!(text.contains("below 16384, in fewer operations than exp2/log2"), "{text}");
    }
    let o = shade(&sp, &["--material-data", "table"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(text.contains("materials: 2 materials fetched per pixel"), "{text}");
    assert!(text.contains("repeated squaring needs baked materials"), "{text}");
    // Nine materials: auto reads the table, baked is refused with one line and no output.
    let nine = d.join("nine.json");
    let m = r#"{"ka": [0.1,0.1,0.1], "kd": [0.6,0.6,0.6], "ks": [0.3,0.3,0.3], "shininess": 32}"#;
    let text = SCENE.replacen(
        r#""materials": ["#,
        &format!(r#""materials": [{}, "#, std::iter::repeat_n(m, 7).collect::<Vec<_>>().join(", ")),
        1,
    );
    std::fs::write(&nine, text).expect("scene");
    let o = shade(&nine, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("9 materials fetched per pixel"));
    std::fs::remove_file(&out).expect("output written");
    let args =
        argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &nine, &"-o", &out, &"--material-data", &"baked"]);
    expect_refused(&args, &["nine.json", "materials", "1 to 8", "has 9"], &[&out]);
    // validate says which it shaded with.
    for (extra, line) in
        [("auto", "materials: baked into the pipeline"), ("table", "materials: read from the table")]
    {
        let o = run(&argv(&[&"validate", &"--gbuffer", &gp, &"--scene", &sp, &"--material-data", &extra]));
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains(line), "{extra}");
    }
}

#[test]
fn an_unknown_device_is_a_clear_error() {
    if !have_gpu("cli_unknown_device") {
        return;
    }
    let d = tmp("unknown-device");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out.png");
    for (sel, needle) in [("5", "index 5"), ("no such device", "\"no such device\"")] {
        let args = argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &sp, &"-o", &out, &"--device", &sel]);
        expect_refused(&args, &[needle, "vkphong devices"], &[&out]);
    }
    // VKPHONG_DEVICE chooses the device too, and --device overrides it.
    let shade = |extra: &[&str]| {
        let mut v = argv(&[&"shade", &"--gbuffer", &gp, &"--scene", &sp, &"-o", &out]);
        v.extend(extra.iter().map(std::ffi::OsString::from));
        v
    };
    let o = bin().env("VKPHONG_DEVICE", "no such device").args(shade(&[])).output().expect("run");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("\"no such device\"") && stderr(&o).contains("VKPHONG_DEVICE"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
    let o =
        bin().env("VKPHONG_DEVICE", "no such device").args(shade(&["--device", "0"])).output().expect("run");
    assert!(o.status.success(), "--device 0 over a bad VKPHONG_DEVICE: {}", stderr(&o));
    assert!(out.exists());
    std::fs::remove_file(&out).expect("remove");
    let o = bin().env("VKPHONG_DEVICE", "0").args(shade(&[])).output().expect("run");
    assert!(o.status.success(), "VKPHONG_DEVICE=0: {}", stderr(&o));
}

#[test]
fn render_writes_all_its_outputs_or_none() {
    if !have_gpu("cli_render_outputs") {
        return;
    }
    let d = tmp("render-outputs");
    let out = d.join("r.png");
    let missing = d.join("no-such-folder").join("g.exr");
    let render = |dump: &Path| {
        argv(&[
            &"render",
            &"-o",
            &out,
            &"--width",
            &"16",
            &"--height",
            &"16",
            &"--samples",
            &"1",
            &"--dump-gbuffer",
            &dump,
        ])
    };
    expect_refused(&render(&missing), &["no-such-folder"], &[&out]);
    let leftovers: Vec<_> = std::fs::read_dir(&d).expect("dir").flatten().map(|e| e.file_name()).collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
    let dump = d.join("g.exr");
    let o = run(&render(&dump));
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [&out, &dump, &d.join("g.scene.json")] {
        assert!(std::fs::metadata(f).is_ok_and(|m| m.len() > 0), "{} missing", f.display());
    }
    // An override's `camera` moves the render's camera: the dump's eye is its position, the image
    // changes, and the dump still validates.
    let overlay = d.join("camera.json");
    std::fs::write(
        &overlay,
        r#"{"camera": {"position": [4, 3, 5], "target": [0, 0.5, 0], "up": [0, 1, 0]}}"#,
    )
    .expect("overlay");
    let moved_out = d.join("moved.png");
    let moved_dump = d.join("moved.exr");
    let mut args = render(&moved_dump);
    args[2] = moved_out.clone().into();
    args.extend(argv(&[&"--scene", &overlay]));
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(d.join("moved.scene.json")).expect("dumped scene");
    let eye: Vec<f64> = serde_json::from_str::<serde_json::Value>(&text).expect("json")["eye"]
        .as_array()
        .expect("eye")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    assert!(
        (eye[0] - 4.0).abs() < 1e-9 && (eye[1] - 3.0).abs() < 1e-9 && (eye[2] - 5.0).abs() < 1e-9,
        "{eye:?}"
    );
    assert_ne!(std::fs::read(&moved_out).expect("moved"), std::fs::read(&out).expect("default"));
    let o = run(&argv(&[&"validate", &"--gbuffer", &moved_dump, &"--scene", &d.join("moved.scene.json")]));
    assert!(o.status.success(), "{}", stderr(&o));
    // An `eye` moves the camera and keeps its orientation: moved by +1 in x, every pixel that sees the
    // floor (y = 0) sees the floor point 1 further in x. (It used to aim at the old eye's target.)
    let eye_of = |scene: &Path| -> Vec<f64> {
        let text = std::fs::read_to_string(scene).expect("dumped scene");
        serde_json::from_str::<serde_json::Value>(&text).expect("json")["eye"]
            .as_array()
            .expect("eye")
            .iter()
            .map(|v| v.as_f64().expect("number"))
            .collect()
    };
    let e0 = eye_of(&d.join("g.scene.json"));
    let eye_overlay = d.join("eye.json");
    std::fs::write(&eye_overlay, format!(r#"{{"eye": [{}, {}, {}]}}"#, e0[0] + 1.0, e0[1], e0[2]))
        .expect("eye");
    let eye_dump = d.join("eyed.exr");
    let mut args = render(&eye_dump);
    args[2] = d.join("eyed.png").into();
    args.extend(argv(&[&"--scene", &eye_overlay]));
    let o = run(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = vkphong::io::exr::read_gbuffer(&dump).expect("default dump");
    let after = vkphong::io::exr::read_gbuffer(&eye_dump).expect("eye dump");
    let covered = |g: &vkphong::GBuffer, i: usize| g.normal[i] != [0.0; 3] && g.position[i][1].abs() < 1e-4;
    let floor: Vec<([f32; 3], [f32; 3])> = (0..before.len())
        .filter(|&i| covered(&before, i) && covered(&after, i))
        .map(|i| (before.position[i], after.position[i]))
        .collect();
    assert!(floor.len() >= 10, "{} floor pixels", floor.len());
    for (a, b) in floor {
        assert!((b[0] - a[0] - 1.0).abs() < 1e-3 && (b[2] - a[2]).abs() < 1e-3, "{a:?} -> {b:?}");
    }
}

#[test]
fn unsupported_output_extension_is_refused() {
    let d = tmp("ext");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out.tiff");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--backend".as_ref(),
        "cpu".as_ref(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unsupported extension"));
    assert!(!out.exists());
}

#[test]
fn devices_lists_lavapipe() {
    if !have_gpu("cli_devices") {
        return;
    }
    let o = run(&["devices"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.starts_with("0: "), "{s}");
    // A value of VKPHONG_VALIDATION that is neither yes nor no is an error, not silently off.
    let o = bin().arg("devices").env("VKPHONG_VALIDATION", "maybe").output().expect("run vkphong");
    assert!(o.status.code() == Some(1) && stderr(&o).contains("VKPHONG_VALIDATION=maybe"), "{}", stderr(&o));
    // VKPHONG_VALIDATION=1 (set by bin()) puts the listing under the validation layer too.
    let o = bin().arg("devices").env("VK_LOADER_DEBUG", "layer").output().expect("run vkphong");
    assert!(o.status.success(), "{}", stderr(&o));
    let log = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(log.contains("Insert instance layer \"VK_LAYER_KHRONOS_validation\""), "{log}");
}

#[test]
fn bench_and_tradeoff_run_and_report() {
    if !have_gpu("bench_and_tradeoff_run_and_report") {
        return;
    }
    // bench with the baseline and copy kernels, as JSON.
    let o = bin()
        .args([
            "bench",
            "--size",
            "64x36",
            "--lights",
            "1,8",
            "--repeat",
            "1",
            "--baseline",
            "--roofline",
            "--json",
        ])
        .output()
        .expect("run vkphong");
    assert!(o.status.success(), "bench failed: {}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("bench --json prints JSON");
    let rows = v["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 2);
    for r in rows {
        for key in ["kernel_ms", "baseline_kernel_ms", "copy_kernel_ms", "mevals_per_s", "first_kernel_ms"] {
            assert!(r[key].as_f64().is_some_and(|x| x > 0.0), "{key} in {r}");
        }
        assert!(r["pipelines_ms"].as_f64().is_some_and(|x| x >= 0.0), "pipelines_ms in {r}");
    }
    // The depth-oct encoding rebuilds positions with the synthetic G-buffer's own camera.
    let o = bin()
        .args([
            "bench",
            "--size",
            "64x36",
            "--lights",
            "2",
            "--repeat",
            "1",
            "--gbuffer-encoding",
            "depth-oct",
        ])
        .output()
        .expect("run vkphong");
    assert!(o.status.success(), "bench depth-oct failed: {}", stderr(&o));
    // tradeoff on a small input, writing its files.
    let dir = tmp("tradeoff");
    let o = bin()
        .args(["tradeoff", "--size", "64x36", "--lights", "16", "--repeat", "1", "--spread", "--out"])
        .arg(&dir)
        .output()
        .expect("run vkphong");
    assert!(o.status.success(), "tradeoff failed: {}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("f32 exact") && out.contains("f32 cull E=1/1024"), "{out}");
    for f in ["tradeoff.csv", "tradeoff.json", "tradeoff.svg", "tradeoff.png"] {
        assert!(std::fs::metadata(dir.join(f)).is_ok_and(|m| m.len() > 0), "{f} missing");
    }
}

/// A scene of 256 small point lights spread over the synthetic terrain (att = 1/(2500 d^2 + 1)), so that
/// error-bounded culling has lights to cull.
fn spread_scene_json() -> String {
    let mut rng = vkphong::synthetic::Rng::new(7);
    let lights: Vec<String> = (0..256)
        .map(|_| {
            let (x, y) = (rng.range(-10.0, 10.0), rng.range(-5.6, 5.6));
            format!(
                r#"{{"type": "point", "position": [{x}, {y}, 1.0], "diffuse": [2,2,2], "specular": [1,1,1], "attenuation": [2500, 0, 1]}}"#
            )
        })
        .collect();
    format!(
        r#"{{"eye": [0, -15, 12], "ambient": [0.05, 0.05, 0.05],
 "materials": [{{"ka": [0.1,0.1,0.1], "kd": [0.6,0.6,0.6], "ks": [0.3,0.3,0.3], "shininess": 32}},
               {{"ka": [0.1,0.0,0.0], "kd": [0.8,0.2,0.1], "ks": [0.5,0.5,0.5], "shininess": 96}}],
 "lights": [{}]}}"#,
        lights.join(",\n")
    )
}

#[test]
fn shade_culls_with_cull_epsilon_and_states_it() {
    if !have_gpu("cli_cull") {
        return;
    }
    let d = tmp("cull");
    let (gp, _) = write_inputs(&d);
    let sp = d.join("spread.json");
    let json = spread_scene_json();
    std::fs::write(&sp, &json).expect("write scene");
    let scene = vkphong::model::parse_scene(&json, "s").expect("scene");
    let reference = vkphong::reference::shade(&gbuffer(), &scene).expect("reference");
    let eps = 1.0 / 1024.0;
    let mut sq_err = Vec::new();
    for (arg, culls, tail) in [("1/1024", true, false), ("0", false, false), ("1/1024", true, true)] {
        let out = d.join(format!("out-{}-{tail}.exr", arg.replace('/', "_")));
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "shade".as_ref(),
            "--gbuffer".as_ref(),
            gp.as_os_str(),
            "--scene".as_ref(),
            sp.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--cull-epsilon".as_ref(),
            arg.as_ref(),
        ];
        if tail {
            args.push("--cull-tail".as_ref());
        }
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(!stderr(&o).contains("validation"), "validation messages: {}", stderr(&o));
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert_eq!(stdout.contains("culled, so each pixel's error"), culls, "{stdout}");
        let (_, _, px) = vkphong::io::exr::read_rgba(&out).expect("read output");
        let max_err = px
            .iter()
            .zip(&reference)
            .flat_map(|(p, r)| (0..3).map(move |c| (p[c] as f64 - r[c]).abs()))
            .fold(0.0, f64::max);
        // At most E per culled light (256 lights) plus f32 rounding; exact where nothing is culled.
        let bound = if culls { eps * 256.0 + 1e-4 } else { 1e-4 };
        assert!(max_err <= bound, "--cull-epsilon {arg}: max error {max_err:.3e} > {bound:.3e}");
        if culls && !tail {
            assert!(max_err > 1e-6, "culling at E = 1/1024 changed nothing: was anything culled?");
        }
        sq_err.push(
            px.iter()
                .zip(&reference)
                .flat_map(|(p, r)| (0..3).map(move |c| (p[c] as f64 - r[c]).powi(2)))
                .sum::<f64>(),
        );
    }
    // The tail estimate removes most of what dropping the culled lights loses.
    assert!(
        sq_err[2] * 4.0 < sq_err[0],
        "--cull-tail: squared error {:.3e} against {:.3e}",
        sq_err[2],
        sq_err[0]
    );
    // A bad bound is refused before anything is written.
    let out = d.join("bad.exr");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--cull-epsilon".as_ref(),
        "-1".as_ref(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--cull-epsilon"), "{}", stderr(&o));
    assert!(!out.exists());
}

/// `shade` reads, shades and writes `--band-pixels` pixels at a time: in bands, the GPU and CPU
/// backends write exactly the file they write in one band, as EXR and as PNG.
#[test]
fn shade_in_bands_writes_what_one_band_writes() {
    if !have_gpu("cli_bands") {
        return;
    }
    let d = tmp("bands");
    let (gp, sp) = write_inputs(&d);
    let shade = |out: &Path, backend: &str, band: &str| {
        let o = run(&[
            "shade".as_ref(),
            "--gbuffer".as_ref(),
            gp.as_os_str(),
            "--scene".as_ref(),
            sp.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--backend".as_ref(),
            backend.as_ref(),
            "--band-pixels".as_ref(),
            band.as_ref(),
        ]);
        assert!(o.status.success(), "{backend}, {band}: {}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    for backend in ["gpu", "cpu"] {
        for ext in ["exr", "png"] {
            let whole = d.join(format!("{backend}-whole.{ext}"));
            let banded = d.join(format!("{backend}-banded.{ext}"));
            let stdout = shade(&whole, backend, "16777216");
            assert!(!stdout.contains(" bands of "), "{stdout}");
            // 300 pixels: 4 rows of 64 per band, 9 bands for 36 rows.
            let stdout = shade(&banded, backend, "300");
            assert!(stdout.contains("in 9 bands of 4 rows"), "{stdout}");
            let (a, b) = (std::fs::read(&whole).unwrap(), std::fs::read(&banded).unwrap());
            assert!(a == b, "{backend} {ext}: the banded file differs from the whole one");
        }
    }
    // validate in bands: the same statistics.
    let validate = |band: &str| -> serde_json::Value {
        let o = run(&[
            "validate".as_ref(),
            "--gbuffer".as_ref(),
            gp.as_os_str(),
            "--scene".as_ref(),
            sp.as_os_str(),
            "--json".as_ref(),
            "--band-pixels".as_ref(),
            band.as_ref(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice(&o.stdout).expect("json")
    };
    let (whole, banded) = (validate("16777216"), validate("300"));
    assert_eq!((&whole["bands"], &banded["bands"]), (&1.into(), &9.into()));
    assert_eq!(whole["stats"], banded["stats"]);
    assert_eq!(whole["background_pixels"], banded["background_pixels"]);
    let exr = vkphong::io::exr::read_rgba(&d.join("gpu-banded.exr")).expect("read");
    assert_eq!((exr.0, exr.1), (64, 36));
    assert!(exr.2.iter().any(|p| p[3] == 1.0 && p[0] > 0.0), "covered pixels were shaded");

    // A material past the scene's table in the last band: the error names the pixel in the whole
    // image, and neither the output nor a temporary file is left.
    let mut g = gbuffer();
    g.normal[33 * 64 + 5] = [0.0, 0.0, 1.0];
    g.position[33 * 64 + 5] = [0.0, 0.0, 0.0];
    g.material[33 * 64 + 5] = 7;
    let bad = d.join("bad-material.exr");
    vkphong::io::exr::write_gbuffer(&bad, &g).expect("write");
    let out = d.join("bad-out.exr");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        bad.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--band-pixels".as_ref(),
        "300".as_ref(),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("bad-material.exr: M: pixel (5, 33) uses material 7, past the scene's table of 2"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(!out.exists());
    let left: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
    // --band-pixels 0 is refused.
    let o = run(&["shade", "--gbuffer", "g.exr", "--scene", "s.json", "-o", "o.exr", "--band-pixels", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("--band-pixels"), "{}", stderr(&o));
}

/// A G-buffer above the in-memory limit (8192 x 8192 pixels): `tradeoff`, which holds it in memory,
/// refuses it naming `shade`; `shade` and `validate` read, shade (and compare) it a band at a time.
#[test]
fn a_gbuffer_above_the_in_memory_limit_is_shaded_band_by_band() {
    if !have_gpu("cli_huge") {
        return;
    }
    let d = tmp("huge");
    let (w, h) = (8200u32, 8200u32);
    assert!(w as u64 * h as u64 > vkphong::gbuffer::MAX_PIXELS);
    // Background everywhere but a 64 x 16 patch at (100, 6000), so the files compress to little.
    let (px, py, pw, ph) = (100u32, 6000u32, 64u32, 16u32);
    let patch = |y0: u32, rows: u32| -> GBuffer {
        let mut g = GBuffer::new(w, rows).expect("band");
        for y in y0.max(py)..(y0 + rows).min(py + ph) {
            for x in px..px + pw {
                let i = ((y - y0) * w + x) as usize;
                g.position[i] = [x as f32 * 0.01, y as f32 * 0.01 - 60.0, 0.0];
                g.normal[i] = [0.1, -0.2, 1.0];
                g.material[i] = x % 2;
            }
        }
        g
    };
    let gp = d.join("huge.exr");
    let sp = d.join("scene.json");
    std::fs::write(&sp, SCENE).expect("scene");
    vkphong::io::exr::write_gbuffer_rows(&gp, w, h, &mut |y0| Ok(patch(y0, 1024.min(h - y0))))
        .expect("write");

    // tradeoff holds the G-buffer in memory to time every variant on it: refused, naming shade.
    let o =
        run(&["tradeoff".as_ref(), "--gbuffer".as_ref(), gp.as_os_str(), "--scene".as_ref(), sp.as_os_str()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("huge.exr") && e.contains("above the limit of 67108864") && e.contains("vkphong shade"),
        "{e}"
    );
    // validate reads, shades and compares it band by band.
    let o = run(&[
        "validate".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["bands"], 5);
    assert_eq!(v["pass"], true);
    assert_eq!(v["stats"]["pixels"], w as u64 * h as u64);
    assert_eq!(v["stats"]["covered"], (pw * ph) as u64);

    let out = d.join("out.exr");
    let o = run(&[
        "shade".as_ref(),
        "--gbuffer".as_ref(),
        gp.as_os_str(),
        "--scene".as_ref(),
        sp.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let background = w as u64 * h as u64 - (pw * ph) as u64;
    assert!(
        stdout
            .contains(&format!("shaded 8200x8200 ({background} background pixels) in 5 bands of 2046 rows")),
        "{stdout}"
    );
    // The patch's rows, with some background around them, against the reference.
    let (y0, rows) = (py - 3, ph + 6);
    let (ow, oh, shaded) = vkphong::io::exr::read_rgba_rows(&out, y0, rows).expect("read rows");
    assert_eq!((ow, oh), (w, h));
    let scene = vkphong::model::parse_scene(SCENE, "scene.json").expect("scene");
    let reference = vkphong::reference::shade(&patch(y0, rows), &scene).expect("reference");
    common::check_image("huge-patch", w, rows, &shaded, &reference, vkphong::metrics::DEFAULT_TOLERANCE);
    assert_eq!(shaded.iter().filter(|p| p[3] == 1.0).count(), (pw * ph) as usize);
    let (_, _, last) = vkphong::io::exr::read_rgba_rows(&out, h - 1, 1).expect("last row");
    assert!(last.iter().all(|p| *p == [0.0; 4]));
}

#[test]
fn tradeoff_never_writes_over_its_inputs() {
    // A scene called tradeoff.json inside --out was replaced by the results JSON.
    let d = tmp("tradeoff-inputs");
    let (gp, sp) = write_inputs(&d);
    let out = d.join("out");
    std::fs::create_dir_all(&out).expect("out");
    let scene = out.join("tradeoff.json");
    std::fs::copy(&sp, &scene).expect("scene");
    let args = argv(&[&"tradeoff", &"--gbuffer", &gp, &"--scene", &scene, &"--repeat", &"1", &"--out", &out]);
    expect_refused(&args, &["tradeoff.json", "--scene input"], &[]);
    assert_eq!(std::fs::read_to_string(&scene).expect("scene"), SCENE);
}

#[test]
fn a_failed_write_to_stdout_is_an_error_not_a_panic() {
    if !have_gpu("cli_stdout") {
        return;
    }
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full");
    let o = bin().arg("devices").stdout(full).output().expect("run vkphong");
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("writing to standard output") && !err.contains("panicked"), "{err}");
    // The folders tradeoff made for --out go again, though no Drop runs on that exit.
    let d = tmp("stdout-folders");
    let made = d.join("new");
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full");
    let o = bin()
        .args(["tradeoff", "--size", "16x16", "--lights", "1", "--repeat", "1", "--out"])
        .arg(made.join("dir"))
        .stdout(full)
        .output()
        .expect("run vkphong");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(!made.exists(), "{} was left behind", made.display());
}

#[test]
fn a_pipe_as_gbuffer_is_refused_without_blocking() {
    let d = tmp("fifo");
    let (_, sp) = write_inputs(&d);
    let fifo = d.join("g.exr");
    let _ = std::fs::remove_file(&fifo);
    assert!(Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
    // No writer: opening it would block for ever. `timeout` ends a hang with status 124.
    let o = Command::new("timeout")
        .arg("60")
        .arg(env!("CARGO_BIN_EXE_vkphong"))
        .args(["shade", "--backend", "cpu", "--gbuffer"])
        .arg(&fifo)
        .arg("--scene")
        .arg(&sp)
        .arg("-o")
        .arg(d.join("o.png"))
        .output()
        .expect("run vkphong");
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("g.exr") && err.contains("not a regular file"), "{err}");
}

#[test]
fn an_interrupted_write_leaves_no_temporary_file() {
    if !have_gpu("cli_interrupt") {
        return;
    }
    // SIGTERM while the EXR is being written: the hidden temporary file goes too. (SIGTERM, not SIGINT:
    // a test runner started in the background inherits SIGINT ignored, and vkphong keeps it so.)
    let d = tmp("interrupt");
    let out = d.join("big.exr");
    let mut child = bin()
        .args(["render", "--width", "4096", "--height", "4096", "--samples", "1", "-o"])
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("run vkphong");
    let temporary = || {
        std::fs::read_dir(&d)
            .expect("dir")
            .flatten()
            .any(|e| e.file_name().to_string_lossy().contains(".tmp-"))
    };
    let start = std::time::Instant::now();
    while !temporary() && start.elapsed().as_secs() < 120 {
        if child.try_wait().expect("wait").is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let caught = temporary();
    assert!(
        Command::new("kill").args(["-TERM", &child.id().to_string()]).status().expect("kill").success()
            || !caught
    );
    let status = child.wait().expect("wait");
    if caught {
        // It dies by the signal, as a shell expects (an exit status of 130 would let a loop go on).
        use std::os::unix::process::ExitStatusExt as _;
        assert_eq!(status.signal(), Some(15), "{status:?}");
    }
    assert!(!temporary(), "a temporary file was left behind");
    println!("temporary file seen before the signal: {caught}");
}
