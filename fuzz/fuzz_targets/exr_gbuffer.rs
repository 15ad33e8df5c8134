//! EXR G-buffers: `read_gbuffer` on arbitrary bytes (written to a scratch file, as it takes a path).
//! A G-buffer it returns must be consistent (every channel holds width x height pixels) and the same
//! when read a band of rows at a time (`GBufferFile::read_rows`, as `vkphong shade` reads).
#![no_main]

use libfuzzer_sys::fuzz_target;
use vkphong::io::exr::read_gbuffer;

fuzz_target!(|data: &[u8]| {
    let path = vkphong_fuzz::scratch_file("input.exr", data);
    if let Ok(g) = read_gbuffer(&path) {
        vkphong_fuzz::check_exr_gbuffer(&path, &g);
    }
});
