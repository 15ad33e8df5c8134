//! Every embedded SPIR-V module passes `spirv-val` (when spirv-tools is installed; CI installs it), and
//! the lighting kernels write each light loop once.

#[test]
fn every_shader_variant_validates() {
    let have = std::process::Command::new("spirv-val").arg("--version").output().is_ok();
    if !have {
        if std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1") {
            panic!("spirv-val is not installed (apt-get install spirv-tools)");
        }
        println!("SKIPPED: spirv-val is not installed (apt-get install spirv-tools)");
        return;
    }
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("spirv");
    std::fs::create_dir_all(&dir).expect("tmp dir");
    assert!(vkphong::shaders::ALL.len() >= 30, "expected every variant to be embedded");
    for (name, bytes) in vkphong::shaders::ALL {
        let path = dir.join(format!("{name}.spv"));
        std::fs::write(&path, bytes).expect("write spv");
        let out = std::process::Command::new("spirv-val")
            .args(["--target-env", "vulkan1.2"])
            .arg(&path)
            .output()
            .expect("run spirv-val");
        assert!(
            out.status.success(),
            "{name}: spirv-val failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// The SPIR-V words of `module` as (opcode, operands) pairs.
fn instructions(module: &[u8]) -> Vec<(u16, Vec<u32>)> {
    let words: Vec<u32> =
        module.chunks_exact(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
    assert_eq!(words.first(), Some(&0x0723_0203), "not little-endian SPIR-V");
    let mut out = Vec::new();
    let mut i = 5; // the header
    while i < words.len() {
        let (count, opcode) = ((words[i] >> 16) as usize, (words[i] & 0xffff) as u16);
        assert!(count > 0 && i + count <= words.len(), "malformed instruction at word {i}");
        out.push((opcode, words[i + 1..i + count].to_vec()));
        i += count;
    }
    out
}

/// The literal string at the start of `operands` (nul-terminated, little-endian words).
fn literal(operands: &[u32]) -> String {
    let bytes: Vec<u8> = operands.iter().flat_map(|w| w.to_le_bytes()).take_while(|&b| b != 0).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// The lighting kernels hold each light's code once, in `[[unroll]]` loops over the specialised light
/// counts. Mesa's front end translates and inlines the whole module before specialisation removes
/// anything, so light slots written out one by one (64 point, 16 directional and 16 spot lights) cost
/// about 1.5 s per pipeline whatever the scene's light count (docs/design.md, "Compilation").
#[test]
fn light_loops_are_written_once() {
    const OP_NAME: u16 = 5;
    const OP_FUNCTION_CALL: u16 = 57;
    const OP_LOOP_MERGE: u16 = 246;
    const UNROLL: u32 = 0x1;
    let mut checked = 0;
    for (name, bytes) in vkphong::shaders::ALL {
        if !name.starts_with("shade.") {
            continue;
        }
        let code = instructions(bytes);
        let names: std::collections::HashMap<u32, String> =
            code.iter().filter(|(op, _)| *op == OP_NAME).map(|(_, o)| (o[0], literal(&o[1..]))).collect();
        let mut calls: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
        for (_, o) in code.iter().filter(|(op, _)| *op == OP_FUNCTION_CALL) {
            let callee = names.get(&o[2]).map(String::as_str).unwrap_or("");
            let callee = callee.split('(').next().unwrap_or("");
            if ["point_light", "dir_light", "spot_light", "aggregate"].contains(&callee) {
                *calls.entry(callee).or_default() += 1;
            }
        }
        for (callee, n) in &calls {
            assert_eq!(*n, 1, "{name}: {callee} is called {n} times: light slots are written out");
        }
        let unrolled = code.iter().filter(|(op, o)| *op == OP_LOOP_MERGE && o[2] & UNROLL != 0).count();
        let light_loops = if name.ends_with(".tailpre") {
            0
        } else if name.contains(".cull") {
            // Directional and spot lights (points go through the tile's list), plus the tail's bins.
            2 + usize::from(name.ends_with(".tail"))
        } else {
            3
        };
        assert_eq!(unrolled, light_loops, "{name}: {unrolled} [[unroll]] loops, expected {light_loops}");
        if light_loops > 0 {
            assert!(calls.contains_key("dir_light"), "{name}: no call of dir_light found (names stripped?)");
        }
        checked += 1;
    }
    assert!(checked >= 30, "only {checked} lighting kernels checked");
}
