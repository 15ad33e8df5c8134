//! Helpers shared by the fuzz targets: the readers under test take paths, so each input is written to a
//! scratch file first.

use std::path::PathBuf;

mod checks;
pub use checks::{check_exr_gbuffer, check_gltf_scene};

/// Writes `bytes` to `name` in this process's scratch folder (`$TMPDIR/vkphong-fuzz-<pid>/`) and returns
/// its path. The folder holds nothing else, so a glTF buffer URI relative to the file names a missing
/// file; the same file is overwritten by every input.
pub fn scratch_file(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vkphong-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create the scratch folder");
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write the scratch file");
    path
}
