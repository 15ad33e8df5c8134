//! Every embedded SPIR-V module passes `spirv-val` (when spirv-tools is installed; CI installs it).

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
