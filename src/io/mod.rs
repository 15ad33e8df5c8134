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
    write_all_atomic(&[(path, bytes)])
}

/// Writes several files together: every one goes to a temporary file beside its target first, and
/// only when all of them are written are they renamed over their targets. If any write fails, every
/// temporary file is removed and no target is touched. (A rename that fails after others succeeded,
/// which needs the folder to change under the command, leaves the earlier targets replaced; a signal
/// handled by [`remove_temporaries`] waits for the renames, so it never splits them.) Two
/// entries that name the same file, however spelled, are refused.
pub fn write_all_atomic(files: &[(&Path, &[u8])]) -> Result<()> {
    for (i, (a, _)) in files.iter().enumerate() {
        for (b, _) in &files[..i] {
            if same_path(a, b) {
                return Err(Error::input(
                    a.display().to_string(),
                    "output",
                    format!("is the same file as the output {}; choose another path", b.display()),
                ));
            }
        }
    }
    let mut written: Vec<(std::path::PathBuf, &Path)> = Vec::new();
    let remove_all = |written: &[(std::path::PathBuf, &Path)]| {
        for (tmp, _) in written {
            let _ = std::fs::remove_file(tmp);
            finish_temporary(tmp);
        }
    };
    for &(path, bytes) in files {
        let (tmp, mut f) = match create_temp_beside(path, &written.len().to_string()) {
            Ok(t) => t,
            Err(e) => {
                remove_all(&written);
                return Err(e);
            }
        };
        let result = f.write_all(bytes).and_then(|()| f.sync_all());
        drop(f);
        if let Err(e) = result {
            let _ = std::fs::remove_file(&tmp);
            finish_temporary(&tmp);
            remove_all(&written);
            return Err(Error::io(path, e));
        }
        written.push((tmp, path));
    }
    // The renames run under the registry's lock: a signal that arrives meanwhile (the CLI's handler
    // calls `remove_temporaries`, which takes the lock) waits for all of them, so an interrupted
    // command leaves either every target replaced or none.
    let Ok(mut registry) = TEMPORARIES.lock() else {
        remove_all(&written);
        return Err(Error::Usage("the temporary-file registry was poisoned".into()));
    };
    if registry.closed {
        // Interrupted between the writes and the renames: the handler has removed the files.
        return Err(Error::io(
            files[0].0,
            std::io::Error::new(std::io::ErrorKind::Interrupted, "interrupted"),
        ));
    }
    for (i, (tmp, path)) in written.iter().enumerate() {
        if let Err(e) = std::fs::rename(tmp, path) {
            for (rest, _) in &written[i..] {
                let _ = std::fs::remove_file(rest);
            }
            registry.files.retain(|p| !written.iter().any(|(t, _)| t == p));
            return Err(Error::io(*path, e));
        }
    }
    registry.files.retain(|p| !written.iter().any(|(t, _)| t == p));
    Ok(())
}

/// The temporary file an atomic write of `path` goes through, created and opened:
/// `.<name>.tmp-<pid>-<n>-<tag>` in the same folder, so the final rename stays within one file
/// system. It is created exclusively (`O_EXCL`: a file or symlink already at that name, planted or
/// stale, is never opened; the next `n` is tried), `n` counts the calls in this process (two threads
/// writing one target never share a temporary file), and a long `<name>` is shortened so the whole
/// stays within 255 bytes. It is registered for [`remove_temporaries`] until [`finish_temporary`].
/// Refuses a `path` that is a folder.
pub(crate) fn create_temp_beside(path: &Path, tag: &str) -> Result<(std::path::PathBuf, std::fs::File)> {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    if std::fs::metadata(path).is_ok_and(|m| m.is_dir()) {
        return Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::IsADirectory, "is a directory")));
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let mut cut = name.len().min(200);
    while !name.is_char_boundary(cut) {
        cut -= 1;
    }
    let short = &name[..cut];
    let mut last = None;
    for _ in 0..64 {
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = dir.join(format!(".{short}.tmp-{}-{n}-{tag}", std::process::id()));
        // Created and registered under the lock, so that `remove_temporaries` sees every file it
        // must remove; after it has run (the process is being interrupted), nothing new is made.
        let Ok(mut registry) = TEMPORARIES.lock() else {
            return Err(Error::Usage("the temporary-file registry was poisoned".into()));
        };
        if registry.closed {
            return Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::Interrupted, "interrupted")));
        }
        match std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => {
                registry.files.push(tmp.clone());
                return Ok((tmp, f));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    Err(Error::io(path, last.unwrap_or_else(|| std::io::Error::other("no free temporary name"))))
}

/// Temporary files being written (see [`create_temp_beside`]); `closed` once
/// [`remove_temporaries`] has run.
struct Temporaries {
    files: Vec<std::path::PathBuf>,
    folders: Vec<std::path::PathBuf>,
    closed: bool,
}

static TEMPORARIES: std::sync::Mutex<Temporaries> =
    std::sync::Mutex::new(Temporaries { files: Vec::new(), folders: Vec::new(), closed: false });

/// Registers folders a command made for its outputs (outermost first), for [`remove_temporaries`] to
/// remove again if they are still empty, until [`forget_made_folders`].
pub fn register_made_folders(folders: &[std::path::PathBuf]) {
    if let Ok(mut t) = TEMPORARIES.lock() {
        t.folders.extend(folders.iter().cloned());
    }
}

/// Forgets folders registered with [`register_made_folders`] (the command kept or removed them).
pub fn forget_made_folders(folders: &[std::path::PathBuf]) {
    if let Ok(mut t) = TEMPORARIES.lock() {
        t.folders.retain(|f| !folders.contains(f));
    }
}

/// Marks the temporary file `tmp` as done with (renamed into place or removed).
pub(crate) fn finish_temporary(tmp: &Path) {
    if let Ok(mut t) = TEMPORARIES.lock() {
        t.files.retain(|p| p != tmp);
    }
}

/// Removes every temporary file an atomic write of this process has created and not yet renamed or
/// removed, and makes later atomic writes fail. For a program that is about to end early (the CLI
/// calls it on SIGINT, SIGTERM and SIGHUP, and when it cannot write to stdout), so that no hidden,
/// half-written file is left behind. (A write that is renaming its files at that moment holds the
/// registry's lock: this waits for its renames, so it never splits them.)
pub fn remove_temporaries() {
    remove_temporaries_then(|| ());
}

/// [`remove_temporaries`], then `f`, still holding the registry's lock: a thread that is about to end
/// the process (by a signal) runs `f` so, and no other thread can meanwhile notice the removal (a
/// failed rename, a refused new temporary file) and end the process its own way first.
pub fn remove_temporaries_then<R>(f: impl FnOnce() -> R) -> R {
    let mut guard = TEMPORARIES.lock();
    if let Ok(t) = guard.as_mut() {
        t.closed = true;
        for tmp in std::mem::take(&mut t.files) {
            let _ = std::fs::remove_file(tmp);
        }
        // remove_dir removes only empty folders: nothing but what the command made can go.
        for d in std::mem::take(&mut t.folders).iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
    }
    let r = f();
    drop(guard);
    r
}

/// Whether `a` and `b` name the same existing file (through links too: same device and inode).
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt as _;
        if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
        false
    }
    #[cfg(not(unix))]
    {
        match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
            (Ok(x), Ok(y)) => x == y,
            _ => false,
        }
    }
}

/// `path` with its folder made absolute and resolved (links, `.` and `..`), for comparing paths of
/// files that may not exist yet; `None` when the folder does not exist.
fn normalised(path: &Path) -> Option<std::path::PathBuf> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    Some(std::fs::canonicalize(dir).ok()?.join(path.file_name()?))
}

/// Whether `a` and `b` name the same file: the same existing file (through links too), or the same
/// place once their folders are resolved (`x.exr` and `./x.exr`).
pub fn same_path(a: &Path, b: &Path) -> bool {
    a == b || same_file(a, b) || normalised(a).is_some_and(|x| Some(x) == normalised(b))
}

/// Refuses an output path that is one of `inputs` (each described, say "the --scene input", with its
/// path), so a command never replaces a file it reads or another of its outputs.
pub fn check_output_is_not_an_input(output: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    for (option, input) in inputs {
        if same_path(output, input) {
            return Err(Error::input(
                output.display().to_string(),
                "output",
                format!("is the same file as {option}; choose another output path"),
            ));
        }
    }
    Ok(())
}

/// The metadata of an input file, refusing a folder or a device: a device never ends (and may block), a
/// folder has no contents. Pipes (`<(...)`) are accepted.
pub fn input_metadata(path: &Path) -> Result<std::fs::Metadata> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    #[cfg(unix)]
    let device = {
        use std::os::unix::fs::FileTypeExt as _;
        meta.file_type().is_char_device() || meta.file_type().is_block_device()
    };
    #[cfg(not(unix))]
    let device = false;
    if meta.is_dir() || device {
        return Err(Error::input(
            path.display().to_string(),
            "file",
            if device { "is a device, not a file" } else { "is a folder, not a file" },
        ));
    }
    Ok(meta)
}

/// Reads a file, refusing files larger than `limit` bytes (by their size before reading, and by what
/// is read, so a device or a pipe cannot make it read forever).
pub fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read as _;
    let too_large = |value: u64| Error::Limit {
        what: format!("{}: the file size", path.display()),
        value,
        limit,
        hint: String::new(),
    };
    let meta = input_metadata(path)?;
    if meta.len() > limit {
        return Err(too_large(meta.len()));
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    f.take(limit + 1).read_to_end(&mut bytes).map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > limit {
        return Err(Error::Limit {
            what: format!("{}: the data read", path.display()),
            value: bytes.len() as u64,
            limit,
            hint: " (more than the limit, at least)".into(),
        });
    }
    Ok(bytes)
}

/// Reads and validates a scene JSON file.
pub fn read_scene(path: &Path) -> Result<Scene> {
    let bytes = read_limited(path, crate::model::MAX_SCENE_BYTES as u64)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| Error::input(path.display().to_string(), "file", "not UTF-8 text"))?;
    crate::model::parse_scene(&text, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn a_link_planted_at_a_temporary_name_is_never_written_through() {
        // Symlinks at this process's next temporary names, to a file that must survive: the write
        // either finds a free name or fails, and never opens a link.
        let d = dir("planted");
        let victim = d.join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        let out = d.join("o.png");
        for n in 0..2000 {
            let _ = std::os::unix::fs::symlink(
                &victim,
                d.join(format!(".o.png.tmp-{}-{n}-0", std::process::id())),
            );
        }
        let result = write_atomic(&out, b"new");
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        if result.is_ok() {
            assert!(std::fs::symlink_metadata(&out).unwrap().file_type().is_file());
            assert_eq!(std::fs::read(&out).unwrap(), b"new");
        }
    }

    #[test]
    fn long_names_keep_their_temporary_name_within_255_bytes() {
        let d = dir("long");
        let out = d.join(format!("{}.png", "e".repeat(250)));
        write_atomic(&out, b"x").unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"x");
    }

    fn dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("vkphong-io-tests-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn writing_several_files_is_all_or_nothing() {
        let d = dir("all-or-nothing");
        let (a, b) = (d.join("a.png"), d.join("b.exr"));
        std::fs::write(&a, b"old").unwrap();
        // The second target is in a missing folder: nothing is written, the old file stays.
        let bad = d.join("missing").join("b.exr");
        let e = write_all_atomic(&[(&a, b"new"), (&bad, b"x")]).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
        assert_eq!(std::fs::read(&a).unwrap(), b"old");
        let names: Vec<_> = std::fs::read_dir(&d).unwrap().flatten().map(|e| e.file_name()).collect();
        assert_eq!(names.len(), 1, "temporary files left: {names:?}");
        // A target that is a folder is refused the same way.
        std::fs::create_dir_all(d.join("c.exr")).unwrap();
        assert!(write_all_atomic(&[(&a, b"new"), (&d.join("c.exr"), b"x")]).is_err());
        assert_eq!(std::fs::read(&a).unwrap(), b"old");
        write_all_atomic(&[(&a, b"new"), (&b, b"b")]).unwrap();
        assert_eq!(
            (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap()),
            (b"new".to_vec(), b"b".to_vec())
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn reading_is_limited_to_regular_files_and_the_limit() {
        let d = dir("read-limited");
        let f = d.join("s.json");
        std::fs::write(&f, [b'x'; 100]).unwrap();
        assert_eq!(read_limited(&f, 100).unwrap().len(), 100);
        let e = read_limited(&f, 99).unwrap_err().to_string();
        assert!(e.contains("s.json") && e.contains("limit of 99"), "{e}");
        let e = read_limited(&d, 1000).unwrap_err().to_string();
        assert!(e.contains("is a folder"), "{e}");
        #[cfg(unix)]
        {
            let e = read_limited(Path::new("/dev/zero"), 1000).unwrap_err().to_string();
            assert!(e.contains("is a device"), "{e}");
        }
        let g = d.join("g.exr");
        std::fs::write(&g, b"g").unwrap();
        assert!(check_output_is_not_an_input(&g, &[("the --gbuffer input", &g)]).is_err());
        #[cfg(unix)]
        {
            let link = d.join("link.exr");
            std::fs::hard_link(&g, &link).unwrap();
            let e = check_output_is_not_an_input(&link, &[("the --gbuffer input", &g)]).unwrap_err();
            assert!(e.to_string().contains("same file as the --gbuffer input"), "{e}");
        }
        assert!(check_output_is_not_an_input(&d.join("new.png"), &[("the --gbuffer input", &g)]).is_ok());
        // Spellings of one path that does not exist yet.
        let x = d.join("x.exr");
        let dotted = d.join(".").join("x.exr");
        assert!(check_output_is_not_an_input(&dotted, &[("the -o output", &x)]).is_err());
        let e = write_all_atomic(&[(&x, b"a"), (&dotted, b"b")]).unwrap_err().to_string();
        assert!(e.contains("same file"), "{e}");
        assert!(!x.exists());
        let _ = std::fs::remove_dir_all(&d);
    }
}
