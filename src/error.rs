//! The library's one error type.
//!
//! Every failure a user can cause or meet names what failed: bad input names its file and field, Vulkan
//! failures name the call and map the `VkResult` to out-of-memory, device-lost or missing-feature.

use std::path::PathBuf;

use ash::vk;

/// Result alias used throughout vkphong.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in vkphong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },

    /// Input data is malformed or out of range. `file` is the file (or `<scene>`/`<gbuffer>` for data
    /// built in code) and `field` the offending field, for example `lights[2].attenuation`.
    #[error("{file}: {field}: {message}")]
    Input {
        /// File the data came from.
        file: String,
        /// Field path within it.
        field: String,
        /// What is wrong.
        message: String,
    },

    /// An input exceeds a documented limit of the engine.
    #[error("{what} is {value}, above the limit of {limit}{hint}")]
    Limit {
        /// What is too large.
        what: String,
        /// Its value.
        value: u64,
        /// The limit.
        limit: u64,
        /// Extra advice (starts with "; " when present).
        hint: String,
    },

    /// The Vulkan loader library could not be loaded.
    #[error(
        "cannot load the Vulkan loader ({0}); install it with `apt-get install libvulkan1 mesa-vulkan-drivers`"
    )]
    Loader(String),

    /// No usable Vulkan device.
    #[error(
        "no Vulkan device found{0}; for the CPU driver (lavapipe) install `apt-get install mesa-vulkan-drivers libvulkan1`"
    )]
    NoDevice(String),

    /// The device lacks a feature, extension or limit vkphong needs.
    #[error("the Vulkan device `{device}` does not support {feature}")]
    MissingFeature {
        /// Device name.
        device: String,
        /// The missing feature, for example `shaderFloat16`.
        feature: String,
    },

    /// The device ran out of memory.
    #[error("out of {kind} memory while {what}{detail}")]
    OutOfMemory {
        /// `device` or `host`.
        kind: &'static str,
        /// What was being allocated.
        what: String,
        /// Size information (starts with ": " when present).
        detail: String,
    },

    /// The device was lost (driver crash, reset or hang).
    #[error("the Vulkan device was lost while {0}")]
    DeviceLost(String),

    /// Any other Vulkan call failure.
    #[error("{what} failed: {result:?}")]
    Vulkan {
        /// The call.
        what: String,
        /// Its result.
        result: vk::Result,
    },

    /// A usage error of the API (for example a frame index out of range).
    #[error("{0}")]
    Usage(String),
}

impl Error {
    /// Bad input in `file` at `field`.
    pub fn input(file: impl Into<String>, field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Input { file: file.into(), field: field.into(), message: message.into() }
    }

    /// Maps a failed Vulkan call onto the matching variant.
    pub fn vk(what: impl Into<String>, result: vk::Result) -> Self {
        let what = what.into();
        match result {
            vk::Result::ERROR_OUT_OF_DEVICE_MEMORY => {
                Error::OutOfMemory { kind: "device", what, detail: String::new() }
            }
            vk::Result::ERROR_OUT_OF_HOST_MEMORY => {
                Error::OutOfMemory { kind: "host", what, detail: String::new() }
            }
            vk::Result::ERROR_DEVICE_LOST => Error::DeviceLost(what),
            _ => Error::Vulkan { what, result },
        }
    }

    /// An I/O failure on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
}

/// Adds `.vk_context("what")` to `VkResult`s.
pub(crate) trait VkContext<T> {
    fn vk_context(self, what: &str) -> Result<T>;
}

impl<T> VkContext<T> for std::result::Result<T, vk::Result> {
    fn vk_context(self, what: &str) -> Result<T> {
        self.map_err(|r| Error::vk(what, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vulkan_results_map_to_what_failed() {
        assert!(matches!(Error::vk("x", vk::Result::ERROR_DEVICE_LOST), Error::DeviceLost(_)));
        assert!(matches!(
            Error::vk("x", vk::Result::ERROR_OUT_OF_DEVICE_MEMORY),
            Error::OutOfMemory { kind: "device", .. }
        ));
        assert!(matches!(
            Error::vk("x", vk::Result::ERROR_OUT_OF_HOST_MEMORY),
            Error::OutOfMemory { kind: "host", .. }
        ));
        let e = Error::vk("vkQueueSubmit (the lighting pass)", vk::Result::ERROR_DEVICE_LOST).to_string();
        assert_eq!(e, "the Vulkan device was lost while vkQueueSubmit (the lighting pass)");
        assert!(Error::vk("vkCreateBuffer", vk::Result::ERROR_INITIALIZATION_FAILED)
            .to_string()
            .contains("vkCreateBuffer"));
    }
}
