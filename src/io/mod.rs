//! Readers and writers: OpenEXR G-buffers and images, PNG, scene JSON files, glTF scenes.
//!
//! Every writer goes through [`write_atomic`]: the bytes go to a temporary file beside the target,
//! which is then renamed over it, so no output is ever left half-written.

pub mod exr;
pub mod gltf;
pub mod png;

use std::io::Write as _;
use std::path::Path;

use crate::error::{Error, Result};
use crate::model::Scene;

/// Writes `bytes` to `path` atomically (temporary file in the same folder, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// Reads a file, refusing files larger than `limit` bytes before reading them.
pub fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.len() > limit {
        return Err(Error::Limit {
            what: format!("{}: the file size", path.display()),
            value: meta.len(),
            limit,
            hint: String::new(),
        });
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads and validates a scene JSON file.
pub fn read_scene(path: &Path) -> Result<Scene> {
    let bytes = read_limited(path, crate::model::MAX_SCENE_BYTES as u64)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| Error::input(path.display().to_string(), "file", "not UTF-8 text"))?;
    crate::model::parse_scene(&text, &path.display().to_string())
}
