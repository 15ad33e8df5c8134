//! `vkphong render`: a small deferred renderer built on the same public API an outside renderer uses.
//!
//! A Vulkan graphics pipeline rasterises the mesh offscreen into position, normal and material
//! attachments (plus depth); the lighting pass ([`LightingPass`], image input) reads those images on the
//! GPU in the same command buffer — no host round trip — and writes an RGBA32F image that is read back,
//! box-filtered down when supersampling, and written as PNG or EXR.
//!
//! Shading modes (the lecture's three): Phong (per-pixel lighting of interpolated vertex normals), flat
//! (one face normal per triangle, from the fragment's position derivatives) and Gouraud (the lighting
//! kernel shades a vertex "G-buffer", the rasteriser interpolates the colours).

use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use glam::{DMat4, DVec3};

use crate::error::{Error, Result};
use crate::gbuffer::GBuffer;
use crate::gpu::{
    memory_barrier, Buffer, Commands, Device, Framebuffer, GraphicsPipeline, Image, Location, PipelineLayout,
    RenderPass, ShaderModule, TexelView, Timestamps,
};
use crate::mesh::{Mesh, Vertex};
use crate::model::{DirectionalLight, Light, PointLight, Scene, Space};
use crate::shade::{
    BufferEncoding, BufferRange, FrameInputs, GBufferInput, InputKind, LightData, LightingPass,
    LightingPassDesc, MaterialData, OutputKind, OutputTarget, Precision, SpecularAccuracy,
};

/// The lecture's three shading modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ShadingMode {
    /// Per-pixel lighting with interpolated vertex normals (the default).
    #[default]
    Phong,
    /// One face normal per triangle.
    Flat,
    /// Lighting per vertex, colours interpolated.
    Gouraud,
}

impl ShadingMode {
    /// Parses `phong`, `flat` or `gouraud`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "phong" => Some(ShadingMode::Phong),
            "flat" => Some(ShadingMode::Flat),
            "gouraud" => Some(ShadingMode::Gouraud),
            _ => None,
        }
    }
}

/// How much farther than a perspective camera's near plane geometry may lie and still get a reversed
/// depth (znear / distance) that lavapipe keeps: below about 2^-40 it drops the fragment (measured: a
/// cube 5 away from znear 1e-12 drew nothing, from 1e-11 it drew). [`View::fit_depth`] keeps the
/// scene within 2^32 of it.
pub const MAX_DEPTH_RATIO: f64 = 1_099_511_627_776.0; // 2^40

/// The least near plane [`View::fit_depth`] and [`View::refit_depth`] give a perspective camera, as a
/// fraction of the scene's farthest depth: 2^-32, so that the farthest point's depth is at least
/// 2^-32, well within [`MAX_DEPTH_RATIO`].
const FITTED_NEAR: f64 = 1.0 / 4_294_967_296.0;

/// A camera: pose and projection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// Camera-to-world (rigid); the camera looks along its local -Z with +Y up.
    pub view_to_world: DMat4,
    /// Vertical field of view in radians (perspective), or `None` for orthographic.
    pub yfov: Option<f64>,
    /// Half height of the orthographic view volume.
    pub ymag: f64,
    /// Near plane distance.
    pub znear: f64,
    /// Far plane distance.
    pub zfar: f64,
}

impl View {
    /// The eye position.
    pub fn eye(&self) -> DVec3 {
        self.view_to_world.w_axis.truncate()
    }

    /// World-to-clip for Vulkan (y down in the framebuffer) at `aspect` = width / height, with
    /// reversed depth: the near plane maps to 1. A perspective camera projects with an infinite far
    /// plane, so the depth at distance d is znear / d: with the f32 depth buffer (compared GREATER)
    /// that keeps a resolution of about 2^-24 relative to the distance at any distance, and no point
    /// gets a depth near 0 just for being near a far plane (a finite far plane puts the far side of a
    /// scene at about (znear / zfar) x (margin / zfar), which lavapipe loses below about 2^-40).
    /// `zfar` is not a plane of the projection then (`Renderer::render` cuts by depth beyond it,
    /// [`View::far_cut`]); geometry beyond 2^40 znear ([`MAX_DEPTH_RATIO`]) is lost
    /// on lavapipe. An orthographic camera's depth is linear from `znear` (1) to `zfar` (0).
    pub fn view_proj(&self, aspect: f64) -> DMat4 {
        let view = self.view_to_world.inverse();
        let proj = match self.yfov {
            Some(fov) => DMat4::perspective_infinite_rh(fov, aspect, self.znear),
            None => DMat4::orthographic_rh(
                -self.ymag * aspect,
                self.ymag * aspect,
                -self.ymag,
                self.ymag,
                self.znear,
                self.zfar,
            ),
        };
        // y' = -y (Vulkan's framebuffer y points down) and z' = w - z (reversed depth).
        let flip = DMat4::from_cols(
            glam::DVec4::new(1.0, 0.0, 0.0, 0.0),
            glam::DVec4::new(0.0, -1.0, 0.0, 0.0),
            glam::DVec4::new(0.0, 0.0, -1.0, 0.0),
            glam::DVec4::new(0.0, 0.0, 1.0, 1.0),
        );
        // A perspective projection is scaled as a whole (which leaves every projected point where it
        // is) by a power of two (which leaves the f32 mantissas as they are) so that its clip depth,
        // znear, is about 1 at any scene scale: a scene 1e-30 across would otherwise have clip
        // coordinates below f32's normal range. An orthographic one has w = 1 and needs none. Either
        // way the scale keeps the matrix's largest entry at most 2^120, within f32: a focal factor
        // of 2^28.6 (a field of view of 5e-9) with a near plane of 2^-110 would otherwise overflow.
        let m = flip * proj * view;
        let largest = m.to_cols_array().iter().fold(0.0f64, |a, e| a.max(e.abs()));
        let mut exponent = match self.yfov {
            Some(_) if self.znear > 0.0 => self.znear.log2().round().min(100.0),
            _ => 0.0,
        };
        if largest > 0.0 && largest.is_finite() {
            exponent = exponent.max(largest.log2().ceil() - 120.0);
        }
        m * 2f64.powi(-(exponent.clamp(-1000.0, 1000.0) as i32))
    }

    /// The reversed depth below which the raster shaders discard fragments: znear / zfar for a
    /// perspective camera with a finite far plane (its projection has none, so the far plane cuts by
    /// depth), else 0 (no cut; an orthographic camera's far plane is in its projection).
    pub fn far_cut(&self) -> f32 {
        match self.yfov {
            Some(_) if self.zfar.is_finite() => (self.znear / self.zfar) as f32,
            _ => 0.0,
        }
    }

    /// This view with a perspective near plane raised, where needed, to 2^-32 of the farthest depth
    /// it draws (the box's far side, or the far plane where that is nearer: what lies beyond it is
    /// cut), so that every point drawn keeps a reversed depth lavapipe resolves ([`MAX_DEPTH_RATIO`]).
    /// An orthographic view is returned as it is. A valid view stays valid: the floor is below zfar.
    pub fn with_resolvable_near(mut self, lo: DVec3, hi: DVec3) -> View {
        if self.yfov.is_some() {
            let (_, far) = self.box_depths(lo, hi);
            self.znear = self.znear.max(far.min(self.zfar) * FITTED_NEAR);
        }
        self
    }

    /// Checks the projection: a perspective field of view in (0, pi) and 0 < znear < zfar (zfar may
    /// be infinite: no far cut, see [`View::view_proj`]); an orthographic half height > 0 and
    /// znear < zfar, both finite; a finite
    /// camera-to-world transform.
    pub fn check(&self) -> Result<()> {
        let bad = |what: String| Err(Error::Usage(format!("RenderScene::view: {what}")));
        if !self.view_to_world.is_finite() {
            return bad("the camera-to-world transform is not finite".into());
        }
        let (n, f) = (self.znear, self.zfar);
        match self.yfov {
            Some(fov) if !(fov > 0.0 && fov < std::f64::consts::PI) => {
                bad(format!("yfov {fov} is not in (0, pi)"))
            }
            Some(_) if !(n.is_finite() && n > 0.0 && f > n) => {
                bad(format!("a perspective camera needs 0 < znear < zfar, got {n} and {f}"))
            }
            None if !(self.ymag.is_finite() && self.ymag > 0.0) => {
                bad(format!("ymag {} is not > 0", self.ymag))
            }
            None if !(n.is_finite() && f.is_finite() && f > n) => {
                bad(format!("an orthographic camera needs znear < zfar, both finite, got {n} and {f}"))
            }
            _ => Ok(()),
        }
    }

    /// A perspective camera framing the bounding box `lo..hi` from a three-quarter view (+Y up).
    pub fn framing(lo: DVec3, hi: DVec3) -> View {
        let center = (lo + hi) * 0.5;
        // Scale-free: a scene 1e-9 units across is framed as one 1e9 across. A box of zero size (one
        // point) gets a radius just large enough for the eye to differ from the point in f64.
        let radius = Self::radius(lo, hi);
        let fov = 45f64.to_radians();
        let dir = DVec3::new(0.55, 0.45, 0.7).normalize();
        let dist = radius / (fov * 0.5).sin() * 1.05;
        let eye = center + dir * dist;
        let view_to_world = DMat4::look_at_rh(eye, center, DVec3::Y).inverse();
        View {
            view_to_world,
            yfov: Some(fov),
            ymag: radius,
            znear: (dist - radius * 1.5).max(dist * 1e-3),
            zfar: dist + radius * 1.5,
        }
    }

    /// The nearest and farthest depth (distance along the view axis) of the box `lo..hi`'s corners
    /// from the eye, widened by a margin for the rounding of f32 vertices and of the matrix.
    fn box_depths(&self, lo: DVec3, hi: DVec3) -> (f64, f64) {
        let eye = self.eye();
        let forward = -self.view_to_world.z_axis.truncate().normalize_or_zero();
        let (mut near, mut far) = (f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..8 {
            let corner = DVec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let depth = (corner - eye).dot(forward);
            near = near.min(depth);
            far = far.max(depth);
        }
        let scale = eye.abs().max_element().max(lo.abs().max_element()).max(hi.abs().max_element());
        let margin = (0.01 * (far - near)).max(scale * 2f64.powi(-20)).max(Self::radius(lo, hi) * 1e-3);
        (near - margin, far + margin)
    }

    /// Fits both depth planes to the bounding box `lo..hi` as seen from the current eye (after the
    /// camera moved): the far plane just beyond the box, the near plane just before it, at most
    /// 2^32 times nearer than the far one (the eye may be inside the box; with reversed f32 depth a
    /// near plane that close costs no resolution).
    pub fn refit_depth(mut self, lo: DVec3, hi: DVec3) -> View {
        let (near, far) = self.box_depths(lo, hi);
        self.zfar = far.max(Self::radius(lo, hi) * 1e-3);
        self.znear = near.max(self.zfar * FITTED_NEAR);
        self
    }

    /// Fits the depth planes the camera leaves open to the bounding box, by the depths of its corners
    /// along the view axis: a camera without a far plane gets one just beyond the box, and a
    /// perspective `znear` of 0 (which exporters write, against the spec) becomes the box's near side,
    /// and in both cases at least 2^-32 of the box's farthest depth (so a given `znear` nearer than
    /// that is raised to it). An orthographic camera's
    /// planes also close in on the box where it lies within their range: its depth is linear, so a
    /// far plane at 1e9 would leave the scene a few distinct depths. That clips nothing the camera's
    /// own planes would keep. (A perspective camera's far plane does not clip in the projection;
    /// the render cuts fragments beyond it by depth.)
    pub fn fit_depth(mut self, lo: DVec3, hi: DVec3) -> View {
        let (box_near, box_far) = self.box_depths(lo, hi);
        let given_far = self.zfar.is_finite() && self.zfar > self.znear.max(0.0);
        let given_near = if self.znear.is_nan() { 0.0 } else { self.znear.max(0.0) };
        if self.yfov.is_some() {
            // A perspective zfar is not in the projection (view_proj) but cuts by depth: it is kept,
            // or set beyond the box.
            if !given_far {
                self.zfar = box_far.max(given_near * 2.0).max(Self::radius(lo, hi) * 1e-3);
            }
            // The near plane: the camera's, or (znear 0) the box's near side, and in both cases at
            // least 2^-32 of the farthest depth drawn (the box's far side, or the far plane where
            // that is nearer: beyond it fragments are cut), so that every point drawn keeps a depth
            // lavapipe resolves. That clips geometry nearer than the floor: for a sky dome 1e6 away
            // and no far plane, what lies within 2.3e-4 of the eye.
            self.znear = if given_near > 0.0 { given_near } else { box_near };
            self = self.with_resolvable_near(lo, hi);
            // (A box wholly behind the eye: nothing is visible; any positive plane does.)
            if self.znear.is_nan() || self.znear <= 0.0 {
                self.znear = Self::radius(lo, hi) * 1e-6;
            }
            if self.znear >= self.zfar {
                if given_far {
                    // The box lies wholly beyond the camera's far plane (znear 0 was fitted to its
                    // near side): nothing is drawn, and the far plane stays.
                    self.znear = self.zfar * FITTED_NEAR;
                } else {
                    self.zfar = self.znear * 2.0;
                }
            }
        } else {
            let far = if given_far { self.zfar.min(box_far) } else { box_far };
            let near = given_near.max(box_near);
            if near < far {
                self.znear = near;
                self.zfar = far;
            } else if !given_far {
                // The box lies wholly before the near plane or behind the eye: nothing is visible
                // either way.
                self.znear = given_near;
                self.zfar =
                    if given_near > 0.0 { given_near * 2.0 } else { box_far.abs().max(Self::radius(lo, hi)) };
            }
        }
        self
    }

    /// Half the diagonal of the box `lo..hi`, at least 2^-40 of its centre's distance from the origin
    /// and 1e-100: a point gets a size the f64 camera math can work with.
    fn radius(lo: DVec3, hi: DVec3) -> f64 {
        let center = (lo + hi) * 0.5;
        ((hi - lo).length() * 0.5).max(center.length() * 2f64.powi(-40)).max(1e-100)
    }

    /// The eye the lighting uses: the camera's position for a perspective camera; for an orthographic
    /// one, whose view direction is the same at every pixel, a point behind the camera 2^20 times
    /// farther than any point of the box is from the camera, so that V = normalize(eye - P) is that
    /// direction to within 2^-20 radians at every point of the box (the scene model has point eyes
    /// only). The eye stays within 2^61 of the origin (the model's coordinate limit is 2^62); a scene
    /// that far out gets a less exact direction.
    pub fn shading_eye(&self, lo: DVec3, hi: DVec3) -> DVec3 {
        if self.yfov.is_some() {
            return self.eye();
        }
        let center = (lo + hi) * 0.5;
        let radius = Self::radius(lo, hi);
        let back = self.view_to_world.z_axis.truncate().normalize_or_zero();
        let room = (2f64.powi(61) - self.eye().abs().max_element()).max(0.0);
        let reach = ((radius + (center - self.eye()).length()) * 1_048_576.0).min(room);
        self.eye() + back * reach
    }
}

/// The default light rig for scenes without lights: a headlight at the camera (it moves with the
/// viewer), a key light from the camera's upper left, and a little ambient light.
pub fn default_rig() -> Vec<Light> {
    vec![
        Light::Point(PointLight {
            range: None,
            position: DVec3::ZERO,
            diffuse: DVec3::splat(0.25),
            specular: DVec3::splat(0.2),
            attenuation: crate::model::Attenuation::NONE,
            space: Space::View,
        }),
        Light::Directional(DirectionalLight {
            direction: DVec3::new(0.6, -0.8, -0.5),
            diffuse: DVec3::splat(0.6),
            specular: DVec3::splat(0.5),
            space: Space::View,
        }),
        Light::Ambient(DVec3::splat(0.08)),
    ]
}

/// What to render: world-space mesh, scene (materials, lights; `eye` and `view_to_world` are set from
/// the view when rendering) and camera.
#[derive(Clone, Debug)]
pub struct RenderScene {
    /// Triangles in world space.
    pub mesh: Mesh,
    /// Materials and lights.
    pub scene: Scene,
    /// Camera.
    pub view: View,
    /// Per material: whether its back faces are culled (glTF's `doubleSided: false`, its default).
    /// A material past the list is double-sided: its back faces are drawn and lit from their own side
    /// (the normal reversed), in every shading mode.
    pub cull_back_faces: Vec<bool>,
}

/// Options of one render.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Supersampling: render `samples` x `samples` pixels per output pixel, then box-filter.
    pub samples: u32,
    /// Shading mode.
    pub shading: ShadingMode,
    /// Kernel precision.
    pub precision: Precision,
    /// Specular evaluation.
    pub accuracy: SpecularAccuracy,
    /// Also read the G-buffer back (at the rendered, supersampled resolution).
    pub keep_gbuffer: bool,
    /// Where the lighting kernel reads its lights from (see [`LightingPassDesc::bake_lights`]).
    pub light_data: LightData,
    /// Where the lighting kernel reads the material table from (see
    /// [`LightingPassDesc::bake_materials`]).
    pub material_data: MaterialData,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            width: 1280,
            height: 720,
            samples: 1,
            shading: ShadingMode::Phong,
            precision: Precision::F32,
            accuracy: SpecularAccuracy::Accurate,
            keep_gbuffer: false,
            light_data: LightData::Uniform,
            material_data: MaterialData::Table,
        }
    }
}

impl RenderOptions {
    /// The size of the render targets, width and height times samples, or the limit it passes: at
    /// most [`crate::gbuffer::MAX_PIXELS`] pixels (the render path holds its whole G-buffer) and
    /// `max_image_dimension` (the device's maxImageDimension2D) per side. [`Renderer::render`] checks
    /// this first; call it beforehand to attach the error to your own options.
    pub fn target_extent(&self, max_image_dimension: u32) -> Result<[u32; 2]> {
        let s = self.samples.clamp(1, 8) as u64;
        // In u64: width and height are any u32, so their products with the samples can pass u32.
        let wide = [self.width.max(1) as u64 * s, self.height.max(1) as u64 * s];
        let pixels = wide[0].saturating_mul(wide[1]);
        if pixels > crate::gbuffer::MAX_PIXELS {
            return Err(Error::Limit {
                what: "the render size (width x height x samples^2) in pixels".into(),
                value: pixels,
                limit: crate::gbuffer::MAX_PIXELS,
                hint: " (8192 x 8192: the render path holds its whole G-buffer)".into(),
            });
        }
        if wide[0] > max_image_dimension as u64 || wide[1] > max_image_dimension as u64 {
            return Err(Error::Limit {
                what: "the render size (width or height x samples)".into(),
                value: wide[0].max(wide[1]),
                limit: max_image_dimension as u64,
                hint: " (maxImageDimension2D)".into(),
            });
        }
        // Both sides are at most max_image_dimension, a u32.
        Ok([wide[0] as u32, wide[1] as u32])
    }
}

/// Times of one render, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RenderTimings {
    /// Host time uploading the mesh.
    pub upload_ms: f64,
    /// GPU time of the G-buffer raster pass (Gouraud: the vertex lighting dispatch plus the raster pass).
    pub gbuffer_ms: f64,
    /// GPU time of the lighting pass (Gouraud: 0, included above).
    pub shading_ms: f64,
    /// Host time reading back and downsampling.
    pub readback_ms: f64,
    /// Wall time of the render (after pipelines exist).
    pub total_ms: f64,
    /// Host time creating pipelines and render targets in this call.
    pub setup_ms: f64,
}

/// The result of a render.
#[derive(Clone, Debug)]
pub struct Rendered {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Linear RGB + coverage, row-major, box-filtered.
    pub pixels: Vec<[f32; 4]>,
    /// The G-buffer as rendered (with `keep_gbuffer`), at width x samples by height x samples.
    pub gbuffer: Option<GBuffer>,
    /// The world-to-clip transform the G-buffer was rendered with ([`View::view_proj`]: defined up to a
    /// positive scale, so divide by w).
    pub view_proj: DMat4,
    /// The scene as shaded (eye and camera set, view lights included).
    pub scene: Scene,
    /// Timing breakdown.
    pub timings: RenderTimings,
    /// Triangles drawn.
    pub triangles: usize,
    /// Whether the lights were baked into the lighting pipeline ([`RenderOptions::light_data`]).
    pub baked_lights: bool,
    /// Whether the material table was baked ([`RenderOptions::material_data`]), and whether x^alpha
    /// was then computed by repeated squaring.
    pub baked_materials: Option<bool>,
}

const POS_FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;
const NRM_FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;
const MAT_FORMAT: vk::Format = vk::Format::R32_UINT;
const OUT_FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;
const DEPTH_FORMAT: vk::Format = vk::Format::D32_SFLOAT;
/// Bit 31 of a vertex's material in the raster passes' vertex buffer: its triangles' back faces are
/// culled (the raster shaders' CULL_BACK_BIT).
const CULL_BACK_BIT: u32 = 0x8000_0000;

/// Render targets of one size. Field order is drop order: the framebuffers before their images.
struct Targets {
    gbuffer_fb: Framebuffer,
    gouraud_fb: Framebuffer,
    position: Image,
    normal: Image,
    material: Image,
    _depth: Image,
    output: Image,
    readback: Buffer,
    /// Position, normal and material readbacks: three buffers, since one would pass the device's
    /// largest allocation (2 GiB on lavapipe) at sizes the G-buffer images themselves fit.
    gbuffer_readback: Option<[Buffer; 3]>,
    extent: vk::Extent2D,
}

/// Graphics pipelines with their layout and render pass. Field order is drop order: the pipelines
/// before the layout and the render pass.
struct Raster {
    pipelines: Vec<GraphicsPipeline>,
    layout: PipelineLayout,
    render_pass: RenderPass,
    _modules: [ShaderModule; 2],
    device: Arc<Device>,
}

fn shader(device: &Arc<Device>, name: &str) -> Result<ShaderModule> {
    let spirv = crate::shaders::ALL
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, s)| *s)
        .ok_or_else(|| Error::Usage(format!("no shader {name}")))?;
    ShaderModule::new(device, name, spirv)
}

fn attachment(format: vk::Format, final_layout: vk::ImageLayout, store: bool) -> vk::AttachmentDescription {
    vk::AttachmentDescription::default()
        .format(format)
        .samples(vk::SampleCountFlags::TYPE_1)
        .load_op(vk::AttachmentLoadOp::CLEAR)
        .store_op(if store { vk::AttachmentStoreOp::STORE } else { vk::AttachmentStoreOp::DONT_CARE })
        .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
        .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
        .initial_layout(vk::ImageLayout::UNDEFINED)
        .final_layout(final_layout)
}

impl Raster {
    /// The G-buffer pass (`gouraud = false`: 3 colour attachments, pipelines [phong, flat]) or the
    /// Gouraud pass (1 colour attachment, pipelines [gouraud, -]).
    fn new(device: &Arc<Device>, gouraud: bool) -> Result<Self> {
        let read = vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL;
        let mut attachments = if gouraud {
            vec![attachment(OUT_FORMAT, vk::ImageLayout::TRANSFER_SRC_OPTIMAL, true)]
        } else {
            vec![
                attachment(POS_FORMAT, read, true),
                attachment(NRM_FORMAT, read, true),
                attachment(MAT_FORMAT, read, true),
            ]
        };
        let colors = attachments.len() as u32;
        attachments.push(attachment(DEPTH_FORMAT, vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL, false));
        let color_refs: Vec<vk::AttachmentReference> = (0..colors)
            .map(|i| vk::AttachmentReference {
                attachment: i,
                layout: vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
            })
            .collect();
        let depth_ref = vk::AttachmentReference {
            attachment: colors,
            layout: vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL,
        };
        let subpass = [vk::SubpassDescription::default()
            .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
            .color_attachments(&color_refs)
            .depth_stencil_attachment(&depth_ref)];
        // Before: earlier uses of the images (previous frame's compute reads / copies) finish.
        // After: the colour writes are visible to the lighting kernel (or the readback copy).
        let dependencies = [
            vk::SubpassDependency {
                src_subpass: vk::SUBPASS_EXTERNAL,
                dst_subpass: 0,
                src_stage_mask: vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                dst_stage_mask: vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT
                    | vk::PipelineStageFlags::EARLY_FRAGMENT_TESTS
                    | vk::PipelineStageFlags::LATE_FRAGMENT_TESTS,
                src_access_mask: vk::AccessFlags::empty(),
                dst_access_mask: vk::AccessFlags::COLOR_ATTACHMENT_WRITE
                    | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_WRITE
                    | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_READ,
                dependency_flags: vk::DependencyFlags::empty(),
            },
            vk::SubpassDependency {
                src_subpass: 0,
                dst_subpass: vk::SUBPASS_EXTERNAL,
                src_stage_mask: vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
                dst_stage_mask: vk::PipelineStageFlags::COMPUTE_SHADER | vk::PipelineStageFlags::TRANSFER,
                src_access_mask: vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
                dst_access_mask: vk::AccessFlags::SHADER_READ | vk::AccessFlags::TRANSFER_READ,
                dependency_flags: vk::DependencyFlags::empty(),
            },
        ];
        let rp_info = vk::RenderPassCreateInfo::default()
            .attachments(&attachments)
            .subpasses(&subpass)
            .dependencies(&dependencies);
        let render_pass = RenderPass::new(
            device,
            if gouraud { "vkphong gouraud pass" } else { "vkphong gbuffer pass" },
            &rp_info,
        )?;
        let layout = PipelineLayout::new(
            device,
            "vkphong raster layout",
            &[],
            vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
            80,
        )?;
        let (vs, fs) =
            if gouraud { ("gouraud.vert", "gouraud.frag") } else { ("gbuffer.vert", "gbuffer.frag") };
        let modules = [shader(device, vs)?, shader(device, fs)?];
        let mut raster =
            Raster { pipelines: Vec::new(), layout, render_pass, _modules: modules, device: device.clone() };
        let variants: &[bool] = if gouraud { &[false] } else { &[false, true] };
        for &flat in variants {
            let p = raster.pipeline(colors, gouraud, flat)?;
            raster.pipelines.push(p);
        }
        Ok(raster)
    }

    fn pipeline(&self, colors: u32, gouraud: bool, flat: bool) -> Result<GraphicsPipeline> {
        let spec_entry = [vk::SpecializationMapEntry { constant_id: 0, offset: 0, size: 4 }];
        let flat_value = (flat as u32).to_le_bytes();
        let spec = vk::SpecializationInfo::default().map_entries(&spec_entry).data(&flat_value);
        let stages = [
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::VERTEX)
                .module(self._modules[0].raw())
                .name(c"main"),
            vk::PipelineShaderStageCreateInfo::default()
                .stage(vk::ShaderStageFlags::FRAGMENT)
                .module(self._modules[1].raw())
                .name(c"main")
                .specialization_info(&spec),
        ];
        let stride = std::mem::size_of::<Vertex>() as u32;
        let (bindings, attrs): (Vec<_>, Vec<_>) = if gouraud {
            (
                vec![
                    vk::VertexInputBindingDescription {
                        binding: 0,
                        stride,
                        input_rate: vk::VertexInputRate::VERTEX,
                    },
                    vk::VertexInputBindingDescription {
                        binding: 1,
                        stride: 16,
                        input_rate: vk::VertexInputRate::VERTEX,
                    },
                    // The back sides' colours: the second half of the colour buffer.
                    vk::VertexInputBindingDescription {
                        binding: 2,
                        stride: 16,
                        input_rate: vk::VertexInputRate::VERTEX,
                    },
                ],
                vec![
                    vk::VertexInputAttributeDescription {
                        location: 0,
                        binding: 0,
                        format: vk::Format::R32G32B32_SFLOAT,
                        offset: 0,
                    },
                    vk::VertexInputAttributeDescription {
                        location: 1,
                        binding: 1,
                        format: vk::Format::R32G32B32A32_SFLOAT,
                        offset: 0,
                    },
                    vk::VertexInputAttributeDescription {
                        location: 2,
                        binding: 0,
                        format: vk::Format::R32_UINT,
                        offset: 24,
                    },
                    vk::VertexInputAttributeDescription {
                        location: 3,
                        binding: 2,
                        format: vk::Format::R32G32B32A32_SFLOAT,
                        offset: 0,
                    },
                ],
            )
        } else {
            (
                vec![vk::VertexInputBindingDescription {
                    binding: 0,
                    stride,
                    input_rate: vk::VertexInputRate::VERTEX,
                }],
                vec![
                    vk::VertexInputAttributeDescription {
                        location: 0,
                        binding: 0,
                        format: vk::Format::R32G32B32_SFLOAT,
                        offset: 0,
                    },
                    vk::VertexInputAttributeDescription {
                        location: 1,
                        binding: 0,
                        format: vk::Format::R32G32B32_SFLOAT,
                        offset: 12,
                    },
                    vk::VertexInputAttributeDescription {
                        location: 2,
                        binding: 0,
                        format: vk::Format::R32_UINT,
                        offset: 24,
                    },
                ],
            )
        };
        let vertex_input = vk::PipelineVertexInputStateCreateInfo::default()
            .vertex_binding_descriptions(&bindings)
            .vertex_attribute_descriptions(&attrs);
        let assembly = vk::PipelineInputAssemblyStateCreateInfo::default()
            .topology(vk::PrimitiveTopology::TRIANGLE_LIST);
        let viewport = vk::PipelineViewportStateCreateInfo::default().viewport_count(1).scissor_count(1);
        // No culling: open meshes (planes, Blender exports) show their back faces, which the G-buffer
        // pass lights from their own side. With the y-flipped projection and Vulkan's y-down framebuffer,
        // counter-clockwise glTF triangles stay counter-clockwise.
        let raster = vk::PipelineRasterizationStateCreateInfo::default()
            .polygon_mode(vk::PolygonMode::FILL)
            .cull_mode(vk::CullModeFlags::NONE)
            .front_face(vk::FrontFace::COUNTER_CLOCKWISE)
            .line_width(1.0);
        let multisample = vk::PipelineMultisampleStateCreateInfo::default()
            .rasterization_samples(vk::SampleCountFlags::TYPE_1);
        let depth = vk::PipelineDepthStencilStateCreateInfo::default()
            .depth_test_enable(true)
            .depth_write_enable(true)
            .depth_compare_op(vk::CompareOp::GREATER); // reversed depth (View::view_proj)
        let blend_attachments: Vec<_> = (0..colors)
            .map(|_| {
                vk::PipelineColorBlendAttachmentState::default()
                    .color_write_mask(vk::ColorComponentFlags::RGBA)
            })
            .collect();
        let blend = vk::PipelineColorBlendStateCreateInfo::default().attachments(&blend_attachments);
        let dynamic_states = [vk::DynamicState::VIEWPORT, vk::DynamicState::SCISSOR];
        let dynamic = vk::PipelineDynamicStateCreateInfo::default().dynamic_states(&dynamic_states);
        let info = [vk::GraphicsPipelineCreateInfo::default()
            .stages(&stages)
            .vertex_input_state(&vertex_input)
            .input_assembly_state(&assembly)
            .viewport_state(&viewport)
            .rasterization_state(&raster)
            .multisample_state(&multisample)
            .depth_stencil_state(&depth)
            .color_blend_state(&blend)
            .dynamic_state(&dynamic)
            .layout(self.layout.raw())
            .render_pass(self.render_pass.raw())
            .subpass(0)];
        let name = if gouraud {
            "vkphong gouraud"
        } else if flat {
            "vkphong gbuffer flat"
        } else {
            "vkphong gbuffer"
        };
        GraphicsPipeline::new(&self.device, name, &info[0])
    }
}

/// Mesh buffers on the device, plus the vertex G-buffer of Gouraud shading.
struct MeshBuffers {
    vertex: Buffer,
    index: Buffer,
    count: u32,
    vertices: u32,
    gouraud: Option<GouraudBuffers>,
}

struct GouraudBuffers {
    pos_view: TexelView,
    nrm_view: TexelView,
    _pos: Buffer,
    _nrm: Buffer,
    colors: Buffer,
    extent: [u32; 2],
}

/// The renderer: raster pipelines, the lighting passes it embeds, render targets.
pub struct Renderer {
    targets: Option<Targets>,
    mesh: Option<MeshBuffers>,
    image_pass: Option<(LightingPassDesc, LightingPass)>,
    vertex_pass: Option<(LightingPassDesc, LightingPass)>,
    gbuffer_raster: Raster,
    gouraud_raster: Raster,
    timestamps: Option<Timestamps>,
    commands: Commands,
    device: Arc<Device>,
}

const GOURAUD_ROW: u32 = 1024;

impl Renderer {
    /// Creates the renderer on a vkphong-created device (it submits to its queue).
    pub fn new(device: &Arc<Device>) -> Result<Self> {
        if !device.owns_queue() {
            return Err(Error::Usage("the renderer needs a device created by vkphong".into()));
        }
        Ok(Renderer {
            targets: None,
            mesh: None,
            image_pass: None,
            vertex_pass: None,
            gbuffer_raster: Raster::new(device, false)?,
            gouraud_raster: Raster::new(device, true)?,
            timestamps: Timestamps::new(device, 4)?,
            commands: Commands::new(device, "vkphong render")?,
            device: device.clone(),
        })
    }

    /// The device.
    pub fn device(&self) -> &Arc<Device> {
        &self.device
    }

    fn ensure_targets(&mut self, extent: vk::Extent2D, keep_gbuffer: bool) -> Result<()> {
        if let Some(t) = &self.targets {
            if t.extent == extent && (t.gbuffer_readback.is_some() || !keep_gbuffer) {
                return Ok(());
            }
        }
        self.targets = None;
        let d = &self.device;
        let color = vk::ImageAspectFlags::COLOR;
        let att = vk::ImageUsageFlags::COLOR_ATTACHMENT
            | vk::ImageUsageFlags::SAMPLED
            | vk::ImageUsageFlags::TRANSFER_SRC;
        let position = Image::new(d, "vkphong gbuffer position", POS_FORMAT, extent, att, color)?;
        let normal = Image::new(d, "vkphong gbuffer normal", NRM_FORMAT, extent, att, color)?;
        let material = Image::new(d, "vkphong gbuffer material", MAT_FORMAT, extent, att, color)?;
        let depth = Image::new(
            d,
            "vkphong depth",
            DEPTH_FORMAT,
            extent,
            vk::ImageUsageFlags::DEPTH_STENCIL_ATTACHMENT,
            vk::ImageAspectFlags::DEPTH,
        )?;
        let output = Image::new(
            d,
            "vkphong lit image",
            OUT_FORMAT,
            extent,
            vk::ImageUsageFlags::STORAGE
                | vk::ImageUsageFlags::TRANSFER_SRC
                | vk::ImageUsageFlags::COLOR_ATTACHMENT,
            color,
        )?;
        let pixels = extent.width as u64 * extent.height as u64;
        let readback = Buffer::new(
            d,
            "vkphong lit readback",
            pixels * 16,
            vk::BufferUsageFlags::TRANSFER_DST,
            Location::Readback,
        )?;
        let gbuffer_readback = if keep_gbuffer {
            let buffer = |name: &str, texel: u64| {
                Buffer::new(d, name, pixels * texel, vk::BufferUsageFlags::TRANSFER_DST, Location::Readback)
            };
            Some([
                buffer("vkphong gbuffer position readback", 16)?,
                buffer("vkphong gbuffer normal readback", 16)?,
                buffer("vkphong gbuffer material readback", 4)?,
            ])
        } else {
            None
        };
        let fb = |pass: &RenderPass, views: &[vk::ImageView], name: &str| {
            let info = vk::FramebufferCreateInfo::default()
                .render_pass(pass.raw())
                .attachments(views)
                .width(extent.width)
                .height(extent.height)
                .layers(1);
            Framebuffer::new(d, name, &info)
        };
        let gbuffer_fb = fb(
            &self.gbuffer_raster.render_pass,
            &[position.view(), normal.view(), material.view(), depth.view()],
            "vkphong gbuffer framebuffer",
        )?;
        let gouraud_fb = fb(
            &self.gouraud_raster.render_pass,
            &[output.view(), depth.view()],
            "vkphong gouraud framebuffer",
        )?;
        self.targets = Some(Targets {
            gbuffer_fb,
            gouraud_fb,
            position,
            normal,
            material,
            _depth: depth,
            output,
            readback,
            gbuffer_readback,
            extent,
        });
        Ok(())
    }

    fn upload_mesh(&mut self, mesh: &Mesh, cull_back_faces: &[bool], gouraud: bool) -> Result<()> {
        let d = &self.device;
        // The raster shaders read bit 31 of a vertex's material as "cull its back faces" (material
        // indices are below the table's size, checked in `render`).
        let flagged: Vec<Vertex> = mesh
            .vertices
            .iter()
            .map(|v| {
                let cull = cull_back_faces.get(v.material as usize).copied().unwrap_or(false);
                Vertex { material: v.material | if cull { CULL_BACK_BIT } else { 0 }, ..*v }
            })
            .collect();
        let vbytes: &[u8] = bytemuck::cast_slice(&flagged);
        let ibytes: &[u8] = bytemuck::cast_slice(&mesh.indices);
        let mut vertex = Buffer::new(
            d,
            "vkphong vertices",
            vbytes.len() as u64,
            vk::BufferUsageFlags::VERTEX_BUFFER,
            Location::Upload,
        )?;
        vertex.write(0, vbytes)?;
        let mut index = Buffer::new(
            d,
            "vkphong indices",
            ibytes.len() as u64,
            vk::BufferUsageFlags::INDEX_BUFFER,
            Location::Upload,
        )?;
        index.write(0, ibytes)?;
        let n = mesh.vertices.len() as u32;
        let gouraud = if gouraud {
            // The vertex G-buffer: every vertex twice, with its normal (the front side) and then with
            // it reversed (the back side, for double-sided faces seen from behind), in rows of
            // GOURAUD_ROW texels padded with background texels.
            let texels_used = n.checked_mul(2).ok_or_else(|| Error::Limit {
                what: "the mesh's vertices for --shading gouraud (two texels each)".into(),
                value: n as u64 * 2,
                limit: u32::MAX as u64,
                hint: String::new(),
            })?;
            let w = GOURAUD_ROW.min(texels_used.max(1));
            let h = texels_used.max(1).div_ceil(w);
            let texels = w as u64 * h as u64;
            let limit = d.info().limits.max_texel_elements;
            if texels > limit {
                return Err(Error::Limit {
                    what: "the mesh's vertices for --shading gouraud (two texels each)".into(),
                    value: texels,
                    limit,
                    hint: " (maxTexelBufferElements)".into(),
                });
            }
            let mut g = GBuffer::new(w, h)?;
            let back = n as usize;
            for (i, v) in mesh.vertices.iter().enumerate() {
                g.position[i] = v.position;
                g.normal[i] = v.normal;
                g.material[i] = v.material;
                g.position[back + i] = v.position;
                g.normal[back + i] = v.normal.map(|c| -c);
                g.material[back + i] = v.material;
            }
            let (pb, nb) = crate::shade::layout::encode_gbuffer(&g, 0..h, BufferEncoding::F32, None)?;
            let texel = vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER;
            let mut pos =
                Buffer::new(d, "vkphong vertex gbuffer positions", pb.len() as u64, texel, Location::Upload)?;
            pos.write(0, &pb)?;
            let mut nrm =
                Buffer::new(d, "vkphong vertex gbuffer normals", nb.len() as u64, texel, Location::Upload)?;
            nrm.write(0, &nb)?;
            let f = vk::Format::R32G32B32A32_SFLOAT;
            let pos_view = TexelView::new(d, "vkphong vertex positions", pos.raw(), f, 0, pb.len() as u64)?;
            let nrm_view = TexelView::new(d, "vkphong vertex normals", nrm.raw(), f, 0, nb.len() as u64)?;
            let colors = Buffer::new(
                d,
                "vkphong vertex colours",
                w as u64 * h as u64 * 16,
                vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::VERTEX_BUFFER,
                Location::Device,
            )?;
            Some(GouraudBuffers { pos_view, nrm_view, _pos: pos, _nrm: nrm, colors, extent: [w, h] })
        } else {
            None
        };
        self.mesh =
            Some(MeshBuffers { vertex, index, count: mesh.indices.len() as u32, vertices: n, gouraud });
        Ok(())
    }

    fn pass<'a>(
        slot: &'a mut Option<(LightingPassDesc, LightingPass)>,
        device: &Arc<Device>,
        desc: LightingPassDesc,
    ) -> Result<&'a mut LightingPass> {
        if slot.as_ref().is_none_or(|(d, _)| *d != desc) {
            *slot = Some((desc, LightingPass::new(device, desc)?));
        }
        slot.as_mut().map(|(_, p)| p).ok_or_else(|| Error::Usage("lighting pass".into()))
    }

    /// The scene as it is shaded under `view`: eye ([`View::shading_eye`]) and camera set.
    pub fn scene_for_view(rs: &RenderScene) -> Scene {
        let mut s = rs.scene.clone();
        s.eye = match rs.mesh.bounds() {
            Some((lo, hi)) => rs.view.shading_eye(lo, hi),
            None => rs.view.eye(),
        };
        s.view_to_world = Some(rs.view.view_to_world);
        s
    }

    /// Destroys the lighting pipelines of baked light sets and material tables
    /// ([`LightingPass::release_baked_pipelines`]);
    /// `render` waits for its work, so this is always safe.
    pub fn release_baked_pipelines(&mut self) {
        for (_, p) in self.image_pass.iter_mut().chain(self.vertex_pass.iter_mut()) {
            p.release_baked_pipelines();
        }
    }

    /// Renders `rs`. The first call with a new size or shading mode also creates render targets and
    /// compiles pipelines (`timings.setup_ms`). The view is checked ([`View::check`]); a perspective
    /// view's near plane is raised where lavapipe could not resolve the scene's depths
    /// ([`View::with_resolvable_near`]), and its `zfar`, if finite, cuts what lies beyond by depth
    /// ([`View::far_cut`]).
    pub fn render(&mut self, rs: &RenderScene, opts: &RenderOptions) -> Result<Rendered> {
        self.device.check_usable()?;
        let t_setup = Instant::now();
        let s = opts.samples.clamp(1, 8);
        let (w, h) = (opts.width.max(1), opts.height.max(1));
        let [ew, eh] = opts.target_extent(self.device.info().limits.max_image_dimension)?;
        let extent = vk::Extent2D { width: ew, height: eh };
        if rs.mesh.indices.is_empty() {
            return Err(Error::input("<scene>", "mesh", "the scene has no triangles"));
        }
        rs.mesh.check("<scene>")?;
        rs.view.check()?;
        let scene = Self::scene_for_view(rs);
        scene.validate("<scene>")?;
        // Every vertex's material lies in the table (so below MAX_MATERIALS, and bit 31 of the raster
        // pass's material attribute is free for CULL_BACK_BIT).
        if let Some((k, v)) =
            rs.mesh.vertices.iter().enumerate().find(|(_, v)| v.material as usize >= scene.materials.len())
        {
            return Err(Error::input(
                "<scene>",
                format!("mesh.vertices[{k}].material"),
                format!("material {} is past the scene's {} materials", v.material, scene.materials.len()),
            ));
        }
        let bake_materials = opts.material_data.bakes(scene.materials.len(), opts.precision)?;
        let gouraud = opts.shading == ShadingMode::Gouraud;
        self.ensure_targets(extent, opts.keep_gbuffer)?;
        let aspect = w as f64 / h as f64;
        // The near plane raised where the scene's farthest depth would otherwise be lost (as the
        // CLI's fit_depth does), and the far plane as a depth cut.
        let view = match rs.mesh.bounds() {
            Some((lo, hi)) => rs.view.with_resolvable_near(lo, hi),
            None => rs.view,
        };
        let view_proj = view.view_proj(aspect);
        let far_cut = view.far_cut();
        let baked_materials =
            bake_materials.then(|| crate::shade::BakedMaterials::squares(&scene, opts.accuracy)).flatten();
        let desc = LightingPassDesc {
            precision: opts.precision,
            accuracy: opts.accuracy,
            input: if gouraud { InputKind::Buffers(BufferEncoding::F32) } else { InputKind::Images },
            output: if gouraud { OutputKind::Buffer } else { OutputKind::Image },
            frames_in_flight: 1,
            specialize: true,
            cull: None,
            cull_tail: false,
            compensated: false,
            light_budget: None,
            pipeline_cache_on_disk: true,
            bake_lights: opts.light_data.bakes(&scene, opts.precision, false, false),
            bake_materials,
        };
        let device = self.device.clone();
        let pass = if gouraud {
            Self::pass(&mut self.vertex_pass, &device, desc)?
        } else {
            Self::pass(&mut self.image_pass, &device, desc)?
        };
        pass.prepare(&scene)?;
        let setup_ms = t_setup.elapsed().as_secs_f64() * 1e3;

        let t_total = Instant::now();
        let t_up = Instant::now();
        self.upload_mesh(&rs.mesh, &rs.cull_back_faces, gouraud)?;
        let upload_ms = t_up.elapsed().as_secs_f64() * 1e3;

        let (Some(targets), Some(mesh)) = (self.targets.as_ref(), self.mesh.as_ref()) else {
            return Err(Error::Usage("render targets missing".into()));
        };
        let cmd = self.commands.begin()?;
        let raw = device.raw();
        if let Some(ts) = &self.timestamps {
            ts.reset(cmd);
            ts.write(cmd, 0);
        }
        let push = RasterPush::new(view_proj, scene.eye, far_cut);
        let pass = if gouraud { self.vertex_pass.as_mut() } else { self.image_pass.as_mut() }
            .map(|(_, p)| p)
            .ok_or_else(|| Error::Usage("lighting pass missing".into()))?;
        if gouraud {
            let Some(gb) = mesh.gouraud.as_ref() else {
                return Err(Error::Usage("vertex G-buffer missing".into()));
            };
            // 1. Light every vertex.
            let range = BufferRange { buffer: gb.colors.raw(), offset: 0, range: gb.colors.size() };
            let inputs =
                FrameInputs::buffers(0, &scene, gb.extent, gb.pos_view.raw(), Some(gb.nrm_view.raw()), range);
            // SAFETY: `cmd` is recording on the renderer's device; the vertex G-buffer's views and
            // colour buffer belong to the mesh, which lives with the renderer, and the render submits
            // and waits before it returns.
            unsafe { pass.record(cmd, &inputs) }?;
            memory_barrier(
                raw,
                cmd,
                (vk::PipelineStageFlags::COMPUTE_SHADER, vk::AccessFlags::SHADER_WRITE),
                (vk::PipelineStageFlags::VERTEX_INPUT, vk::AccessFlags::VERTEX_ATTRIBUTE_READ),
            );
            // 2. Rasterise the colours straight into the output image.
            let clears = [
                vk::ClearValue { color: vk::ClearColorValue { float32: [0.0; 4] } },
                vk::ClearValue { depth_stencil: vk::ClearDepthStencilValue { depth: 0.0, stencil: 0 } },
            ];
            draw(
                raw,
                cmd,
                &self.gouraud_raster,
                0,
                targets.gouraud_fb.raw(),
                extent,
                &clears,
                &push,
                mesh,
                Some(gb.colors.raw()),
            );
            if let Some(ts) = &self.timestamps {
                ts.write(cmd, 1);
                ts.write(cmd, 2);
            }
        } else {
            let clears = [
                vk::ClearValue { color: vk::ClearColorValue { float32: [0.0; 4] } },
                vk::ClearValue { color: vk::ClearColorValue { float32: [0.0; 4] } },
                vk::ClearValue { color: vk::ClearColorValue { uint32: [0; 4] } },
                vk::ClearValue { depth_stencil: vk::ClearDepthStencilValue { depth: 0.0, stencil: 0 } },
            ];
            let pipeline = usize::from(opts.shading == ShadingMode::Flat);
            draw(
                raw,
                cmd,
                &self.gbuffer_raster,
                pipeline,
                targets.gbuffer_fb.raw(),
                extent,
                &clears,
                &push,
                mesh,
                None,
            );
            if let Some(ts) = &self.timestamps {
                ts.write(cmd, 1);
            }
            // The output image: UNDEFINED -> GENERAL for the lighting kernel's stores.
            image_barrier(
                raw,
                cmd,
                targets.output.raw(),
                vk::ImageLayout::UNDEFINED,
                vk::ImageLayout::GENERAL,
                (vk::PipelineStageFlags::TOP_OF_PIPE, vk::AccessFlags::empty()),
                (
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::AccessFlags::SHADER_WRITE | vk::AccessFlags::SHADER_READ,
                ),
                vk::ImageAspectFlags::COLOR,
            );
            // The render pass's outgoing dependency already makes the G-buffer visible to compute.
            let inputs = FrameInputs {
                frame: 0,
                view: 0,
                scene: &scene,
                gbuffer: GBufferInput::images(
                    targets.position.view(),
                    targets.normal.view(),
                    targets.material.view(),
                ),
                output: OutputTarget::Image(targets.output.view()),
                extent: [extent.width, extent.height],
                origin: [0, 0],
                base_index: 0,
                row_stride: extent.width,
                full_extent: [extent.width, extent.height],
                inv_view_proj: None,
                wait: None,
            };
            // SAFETY: `cmd` is recording on the renderer's device; the G-buffer and output images are
            // the renderer's targets, in the layouts the pass expects after the raster pass's
            // barrier, and the render submits and waits before it returns.
            unsafe { pass.record(cmd, &inputs) }?;
            if let Some(ts) = &self.timestamps {
                ts.write(cmd, 2);
            }
            image_barrier(
                raw,
                cmd,
                targets.output.raw(),
                vk::ImageLayout::GENERAL,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                (vk::PipelineStageFlags::COMPUTE_SHADER, vk::AccessFlags::SHADER_WRITE),
                (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_READ),
                vk::ImageAspectFlags::COLOR,
            );
        }
        copy_image(raw, cmd, targets.output.raw(), extent, targets.readback.raw(), 0);
        if let Some(gr) = &targets.gbuffer_readback {
            if !gouraud {
                let read = vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL;
                let src = vk::ImageLayout::TRANSFER_SRC_OPTIMAL;
                for (img, buffer) in
                    [&targets.position, &targets.normal, &targets.material].into_iter().zip(gr)
                {
                    image_barrier(
                        raw,
                        cmd,
                        img.raw(),
                        read,
                        src,
                        (vk::PipelineStageFlags::COMPUTE_SHADER, vk::AccessFlags::SHADER_READ),
                        (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_READ),
                        vk::ImageAspectFlags::COLOR,
                    );
                    copy_image(raw, cmd, img.raw(), extent, buffer.raw(), 0);
                }
            }
        }
        memory_barrier(
            raw,
            cmd,
            (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_WRITE),
            (vk::PipelineStageFlags::HOST, vk::AccessFlags::HOST_READ),
        );
        if let Some(ts) = &self.timestamps {
            ts.write(cmd, 3);
        }
        self.commands.submit_and_wait("the render")?;
        let (mut gbuffer_ms, mut shading_ms) = (0.0, 0.0);
        if let Some(ts) = &self.timestamps {
            let t = ts.read_ns(4)?;
            gbuffer_ms = (t[1] - t[0]) * 1e-6;
            shading_ms = (t[2] - t[1]) * 1e-6;
        }

        let t_rb = Instant::now();
        let (Some(targets), Some(mesh)) = (self.targets.as_ref(), self.mesh.as_ref()) else {
            return Err(Error::Usage("render targets missing".into()));
        };
        let bytes = targets.readback.mapped().ok_or_else(|| Error::Usage("readback not mapped".into()))?;
        let full: &[[f32; 4]] =
            bytemuck::cast_slice(&bytes[..(extent.width as usize * extent.height as usize * 16)]);
        let pixels = box_filter(full, extent.width, extent.height, s);
        let gbuffer = match (&targets.gbuffer_readback, gouraud) {
            (Some(gr), false) => Some(read_gbuffer(gr, extent)?),
            _ => None,
        };
        let readback_ms = t_rb.elapsed().as_secs_f64() * 1e3;
        let _ = mesh.vertices;
        Ok(Rendered {
            width: w,
            height: h,
            pixels,
            gbuffer,
            view_proj,
            scene,
            timings: RenderTimings {
                upload_ms,
                gbuffer_ms,
                shading_ms,
                readback_ms,
                total_ms: t_total.elapsed().as_secs_f64() * 1e3,
                setup_ms,
            },
            triangles: rs.mesh.triangle_count(),
            baked_lights: desc.bake_lights,
            baked_materials,
        })
    }
}

#[allow(clippy::too_many_arguments)]
fn draw(
    raw: &ash::Device,
    cmd: vk::CommandBuffer,
    raster: &Raster,
    pipeline: usize,
    framebuffer: vk::Framebuffer,
    extent: vk::Extent2D,
    clears: &[vk::ClearValue],
    push: &RasterPush,
    mesh: &MeshBuffers,
    colors: Option<vk::Buffer>,
) {
    let begin = vk::RenderPassBeginInfo::default()
        .render_pass(raster.render_pass.raw())
        .framebuffer(framebuffer)
        .render_area(vk::Rect2D { offset: vk::Offset2D { x: 0, y: 0 }, extent })
        .clear_values(clears);
    // SAFETY: `cmd` is recording outside a render pass; the framebuffer matches the pass.
    unsafe { raw.cmd_begin_render_pass(cmd, &begin, vk::SubpassContents::INLINE) };
    // SAFETY: a graphics pipeline of this render pass.
    unsafe { raw.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::GRAPHICS, raster.pipelines[pipeline].raw()) };
    let viewport = [vk::Viewport {
        x: 0.0,
        y: 0.0,
        width: extent.width as f32,
        height: extent.height as f32,
        min_depth: 0.0,
        max_depth: 1.0,
    }];
    // SAFETY: dynamic viewport and scissor state of the pipeline.
    unsafe { raw.cmd_set_viewport(cmd, 0, &viewport) };
    // SAFETY: dynamic scissor state of the pipeline; the rectangle lies within the framebuffer.
    unsafe { raw.cmd_set_scissor(cmd, 0, &[vk::Rect2D { offset: vk::Offset2D { x: 0, y: 0 }, extent }]) };
    // SAFETY: 80 bytes within the layout's vertex + fragment push range.
    unsafe {
        raw.cmd_push_constants(
            cmd,
            raster.layout.raw(),
            vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
            0,
            bytemuck::bytes_of(push),
        )
    };
    // SAFETY: the vertex buffer holds `vertices` vertices and the indices stay below that.
    unsafe { raw.cmd_bind_vertex_buffers(cmd, 0, &[mesh.vertex.raw()], &[0]) };
    if let Some(c) = colors {
        // SAFETY: the colour buffer holds one vec4 per vertex for the front sides, then one per vertex
        // for the back sides (the vertex G-buffer's order).
        unsafe { raw.cmd_bind_vertex_buffers(cmd, 1, &[c, c], &[0, mesh.vertices as u64 * 16]) };
    }
    // SAFETY: the index buffer holds `count` u32 indices.
    unsafe { raw.cmd_bind_index_buffer(cmd, mesh.index.raw(), 0, vk::IndexType::UINT32) };
    // SAFETY: inside the render pass with the pipeline, vertex and index buffers bound; `count`
    // indices, each below the vertex count.
    unsafe { raw.cmd_draw_indexed(cmd, mesh.count, 1, 0, 0, 0) };
    // SAFETY: inside the render pass begun above.
    unsafe { raw.cmd_end_render_pass(cmd) };
}

/// Push constants of the raster shaders: view-projection and eye.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RasterPush {
    view_proj: [f32; 16],
    eye: [f32; 4],
}
const _: () = assert!(std::mem::size_of::<RasterPush>() == 80);

impl RasterPush {
    /// `far_cut`: the depth below which fragments are discarded (znear / zfar: a perspective camera's
    /// far plane, which its infinite projection does not clip), 0 for none.
    fn new(view_proj: DMat4, eye: DVec3, far_cut: f32) -> Self {
        RasterPush {
            view_proj: view_proj.as_mat4().to_cols_array(),
            eye: [eye.x as f32, eye.y as f32, eye.z as f32, far_cut],
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn image_barrier(
    raw: &ash::Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    old: vk::ImageLayout,
    new: vk::ImageLayout,
    src: (vk::PipelineStageFlags, vk::AccessFlags),
    dst: (vk::PipelineStageFlags, vk::AccessFlags),
    aspect: vk::ImageAspectFlags,
) {
    let b = [vk::ImageMemoryBarrier::default()
        .src_access_mask(src.1)
        .dst_access_mask(dst.1)
        .old_layout(old)
        .new_layout(new)
        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .image(image)
        .subresource_range(vk::ImageSubresourceRange {
            aspect_mask: aspect,
            base_mip_level: 0,
            level_count: 1,
            base_array_layer: 0,
            layer_count: 1,
        })];
    // SAFETY: `cmd` is recording; the image belongs to this device.
    unsafe { raw.cmd_pipeline_barrier(cmd, src.0, dst.0, vk::DependencyFlags::empty(), &[], &[], &b) };
}

fn copy_image(
    raw: &ash::Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    extent: vk::Extent2D,
    buffer: vk::Buffer,
    offset: u64,
) {
    let region = [vk::BufferImageCopy {
        buffer_offset: offset,
        buffer_row_length: 0,
        buffer_image_height: 0,
        image_subresource: vk::ImageSubresourceLayers {
            aspect_mask: vk::ImageAspectFlags::COLOR,
            mip_level: 0,
            base_array_layer: 0,
            layer_count: 1,
        },
        image_offset: vk::Offset3D { x: 0, y: 0, z: 0 },
        image_extent: vk::Extent3D { width: extent.width, height: extent.height, depth: 1 },
    }];
    // SAFETY: the image is in TRANSFER_SRC_OPTIMAL; the buffer holds the copy at `offset`.
    unsafe {
        raw.cmd_copy_image_to_buffer(cmd, image, vk::ImageLayout::TRANSFER_SRC_OPTIMAL, buffer, &region)
    };
}

fn read_gbuffer(bufs: &[Buffer; 3], extent: vk::Extent2D) -> Result<GBuffer> {
    fn mapped(b: &Buffer) -> Result<&[u8]> {
        b.mapped().ok_or_else(|| Error::Usage("G-buffer readback not mapped".into()))
    }
    let n = extent.width as usize * extent.height as usize;
    let pos: &[[f32; 4]] = bytemuck::cast_slice(&mapped(&bufs[0])?[..n * 16]);
    let nrm: &[[f32; 4]] = bytemuck::cast_slice(&mapped(&bufs[1])?[..n * 16]);
    let mat: &[u32] = bytemuck::cast_slice(&mapped(&bufs[2])?[..n * 4]);
    Ok(GBuffer {
        width: extent.width,
        height: extent.height,
        position: pos.iter().map(|p| [p[0], p[1], p[2]]).collect(),
        normal: nrm.iter().map(|p| [p[0], p[1], p[2]]).collect(),
        material: mat.to_vec(),
    })
}

/// Averages `s` x `s` blocks of a `w` x `h` image (linear values and coverage).
pub(crate) fn box_filter(px: &[[f32; 4]], w: u32, h: u32, s: u32) -> Vec<[f32; 4]> {
    if s <= 1 {
        return px.to_vec();
    }
    let (ow, oh) = (w / s, h / s);
    let mut out = vec![[0.0f32; 4]; ow as usize * oh as usize];
    let inv = 1.0 / (s * s) as f64;
    for y in 0..oh {
        for x in 0..ow {
            let mut acc = [0.0f64; 4];
            for dy in 0..s {
                let row = ((y * s + dy) * w) as usize;
                for dx in 0..s {
                    let p = px[row + (x * s + dx) as usize];
                    for c in 0..4 {
                        acc[c] += p[c] as f64;
                    }
                }
            }
            out[(y * ow + x) as usize] = acc.map(|v| (v * inv) as f32);
        }
    }
    out
}

/// The built-in default scene: a ground plane, three spheres and a cube with five materials under
/// the default light rig plus a warm and a cool point light. Y up.
pub fn default_scene() -> RenderScene {
    use crate::model::{Attenuation, Material};
    let mut mesh = crate::mesh::plane([0.0, 0.0, 0.0], 4.0, 0);
    // The plane helper lies in z = 0 facing +Z; the default scene is Y up, so turn it.
    for v in &mut mesh.vertices {
        let [x, y, z] = v.position;
        v.position = [x, z, -y];
        let [nx, ny, nz] = v.normal;
        v.normal = [nx, nz, -ny];
    }
    let mut sphere = |c: [f32; 3], r: f32, m: u32| {
        let mut s = crate::mesh::uv_sphere(c, r, 96, 48, m);
        // uv_sphere has its poles on Z; turn it Y up.
        for v in &mut s.vertices {
            let [x, y, z] = v.position;
            let [_, cy, cz] = c;
            v.position = [x, cy + (z - cz), cz - (y - cy)];
            let [nx, ny, nz] = v.normal;
            v.normal = [nx, nz, -ny];
        }
        mesh.append(s);
    };
    sphere([-1.6, 0.9, 0.0], 0.9, 1);
    sphere([0.7, 0.6, 1.2], 0.6, 2);
    sphere([1.5, 1.1, -1.3], 1.1, 3);
    mesh.append(face_cube([-0.3, 0.45, -2.2], 0.45, 4));
    let mat = |name: &str, kd: DVec3, ks: f64, shininess: f64| Material {
        name: Some(name.into()),
        ka: kd * 0.3,
        kd,
        ks: DVec3::splat(ks),
        shininess,
    };
    let materials = vec![
        mat("ground", DVec3::new(0.4, 0.4, 0.37), 0.1, 8.0),
        mat("red plastic", DVec3::new(0.8, 0.12, 0.1), 0.5, 48.0),
        mat("green", DVec3::new(0.15, 0.6, 0.2), 0.3, 16.0),
        mat("blue shiny", DVec3::new(0.1, 0.25, 0.8), 0.8, 128.0),
        mat("gold", DVec3::new(0.7, 0.5, 0.1), 0.6, 64.0),
    ];
    let mut lights = default_rig();
    lights.push(Light::Point(PointLight {
        range: None,
        position: DVec3::new(-3.0, 3.0, 2.5),
        diffuse: DVec3::new(0.9, 0.6, 0.35),
        specular: DVec3::new(1.0, 0.8, 0.6),
        attenuation: Attenuation { a: 0.02, b: 0.05, c: 1.0 },
        space: Space::World,
    }));
    lights.push(Light::Point(PointLight {
        range: None,
        position: DVec3::new(3.5, 2.0, 2.5),
        diffuse: DVec3::new(0.3, 0.45, 0.9),
        specular: DVec3::new(0.6, 0.7, 1.0),
        attenuation: Attenuation { a: 0.02, b: 0.05, c: 1.0 },
        space: Space::World,
    }));
    let view_to_world =
        DMat4::look_at_rh(DVec3::new(5.2, 4.2, 6.4), DVec3::new(0.0, 0.6, -0.3), DVec3::Y).inverse();
    RenderScene {
        mesh,
        scene: Scene {
            eye: view_to_world.w_axis.truncate(),
            ambient: DVec3::ZERO,
            specular: crate::model::SpecularModel::Phong,
            materials,
            lights,
            view_to_world: Some(view_to_world),
        },
        view: View { view_to_world, yfov: Some(40f64.to_radians()), ymag: 1.0, znear: 0.5, zfar: 40.0 },
        cull_back_faces: Vec::new(),
    }
}

/// A cube with one set of four vertices per face (crisp faces under any shading mode).
pub fn face_cube(center: [f32; 3], half: f32, material: u32) -> Mesh {
    let mut mesh = Mesh::default();
    let c = glam::Vec3::from_array(center);
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let mut n = glam::Vec3::ZERO;
            n[axis] = sign;
            let u = glam::Vec3::from_array([0.0; 3]).with_axis((axis + 1) % 3, 1.0);
            let v = n.cross(u);
            let base = mesh.vertices.len() as u32;
            for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let p = c + (n + u * a + v * b) * half;
                mesh.vertices.push(Vertex { position: p.to_array(), normal: n.to_array(), material });
            }
            mesh.indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    mesh
}

trait WithAxis {
    fn with_axis(self, axis: usize, v: f32) -> Self;
}

impl WithAxis for glam::Vec3 {
    fn with_axis(mut self, axis: usize, v: f32) -> Self {
        self[axis] = v;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_extent_does_not_wrap() {
        // 2^31 + 1 times 2 samples wrapped to 2 in u32.
        for (width, samples) in [(2_147_483_649u32, 2u32), (2_147_483_648, 2), (u32::MAX, 8)] {
            let o = RenderOptions { width, height: 720, samples, ..Default::default() };
            assert!(matches!(o.target_extent(16384), Err(Error::Limit { .. })), "{width} x {samples}");
        }
        let o = RenderOptions { width: 1000, height: 500, samples: 2, ..Default::default() };
        assert_eq!(o.target_extent(16384).expect("fits"), [2000, 1000]);
        assert!(o.target_extent(1999).is_err());
    }

    #[test]
    fn box_filter_averages_blocks() {
        let px = vec![[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]];
        let out = box_filter(&px, 2, 2, 2);
        assert_eq!(out, vec![[0.5, 0.5, 0.0, 0.75]]);
    }

    #[test]
    fn face_cube_faces_point_outwards() {
        let m = face_cube([0.0; 3], 1.0, 0);
        assert_eq!(m.triangle_count(), 12);
        for t in m.indices.chunks(3) {
            let [a, b, c] =
                [t[0], t[1], t[2]].map(|i| glam::Vec3::from_array(m.vertices[i as usize].position));
            let n = (b - a).cross(c - a);
            let centroid = (a + b + c) / 3.0;
            assert!(n.dot(centroid) > 0.0, "triangle {t:?} winds inwards");
        }
    }

    #[test]
    fn framing_sees_the_box() {
        let v = View::framing(DVec3::splat(-1.0), DVec3::splat(1.0));
        let vp = v.view_proj(16.0 / 9.0);
        for corner in [DVec3::splat(-1.0), DVec3::splat(1.0), DVec3::new(1.0, -1.0, 1.0)] {
            let c = vp * corner.extend(1.0);
            let ndc = c.truncate() / c.w;
            assert!(ndc.x.abs() <= 1.0 && ndc.y.abs() <= 1.0 && ndc.z >= 0.0 && ndc.z <= 1.0, "{ndc}");
        }
    }

    #[test]
    fn an_orthographic_eye_gives_the_view_direction_everywhere_in_the_box() {
        // A camera off to the side of a small box, looking along -Z: V at every corner of the box is
        // +Z to within 2^-20 radians.
        let (lo, hi) = (DVec3::new(40.0, -1.0, -1.0), DVec3::new(42.0, 1.0, 1.0));
        let view_to_world = DMat4::from_translation(DVec3::new(0.0, 0.0, 10.0));
        let v = View { view_to_world, yfov: None, ymag: 50.0, znear: 0.1, zfar: 100.0 };
        let eye = v.shading_eye(lo, hi);
        for k in 0..8 {
            let p = DVec3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let angle = (eye - p).normalize().angle_between(DVec3::Z);
            assert!(angle <= 2f64.powi(-20), "corner {p}: {angle}");
        }
        // Perspective cameras shade from their position.
        let p = View { yfov: Some(0.8), ..v };
        assert_eq!(p.shading_eye(lo, hi), p.eye());
        // Far out, the eye stays within the model's coordinate limit.
        let far = View { view_to_world: DMat4::from_translation(DVec3::splat(2f64.powi(61))), ..v };
        assert!(far.shading_eye(lo * 1e17, hi * 1e17).abs().max_element() <= 2f64.powi(62));
    }

    #[test]
    fn a_point_sized_box_is_framed_with_a_finite_camera() {
        for c in [DVec3::ZERO, DVec3::new(3.0, -7.0, 1e9)] {
            let v = View::framing(c, c);
            let vp = v.view_proj(1.5);
            assert!(vp.is_finite() && v.view_to_world.is_finite(), "{c}: {vp}");
            let clip = vp * c.extend(1.0);
            let ndc = clip.truncate() / clip.w;
            assert!(ndc.x.abs() < 1e-2 && ndc.y.abs() < 1e-2 && ndc.z > 0.0 && ndc.z < 1.0, "{c}: {ndc}");
        }
    }

    #[test]
    fn depth_planes_close_in_on_the_box_within_the_cameras_range() {
        let eye = DMat4::look_at_rh(DVec3::new(0.0, 0.0, 5.0), DVec3::ZERO, DVec3::Y).inverse();
        let (lo, hi) = (DVec3::splat(-1.0), DVec3::splat(1.0));
        // Every corner of the box lies between the planes (depth along the view axis).
        let inside = |v: &View, lo: DVec3, hi: DVec3| {
            let forward = -v.view_to_world.z_axis.truncate();
            (0..8).all(|k| {
                let c = DVec3::new(
                    if k & 1 == 0 { lo.x } else { hi.x },
                    if k & 2 == 0 { lo.y } else { hi.y },
                    if k & 4 == 0 { lo.z } else { hi.z },
                );
                let depth = (c - v.eye()).dot(forward);
                depth > v.znear && depth < v.zfar
            })
        };
        // An orthographic camera with znear 0 and zfar 1e9: both planes move to the box's depths 4 to 6.
        let o = View { view_to_world: eye, yfov: None, ymag: 2.0, znear: 0.0, zfar: 1e9 }.fit_depth(lo, hi);
        assert!((o.znear - 3.98).abs() < 1e-9 && (o.zfar - 6.02).abs() < 1e-9, "{o:?}");
        // Off the axis (the box at x = 40, the camera at x = 0): its depths are still 9 to 11.
        let side = DMat4::from_translation(DVec3::new(0.0, 0.0, 10.0));
        let (slo, shi) = (DVec3::new(39.0, -1.0, -1.0), DVec3::new(41.0, 1.0, 1.0));
        let o =
            View { view_to_world: side, yfov: None, ymag: 50.0, znear: 0.1, zfar: 100.0 }.fit_depth(slo, shi);
        assert!(inside(&o, slo, shi) && o.znear > 8.9 && o.zfar < 11.1, "{o:?}");
        // A perspective camera keeps its planes (its far plane is not in the projection, and reversed depth needs
        // no fitting), also rotated.
        let turned =
            DMat4::from_translation(DVec3::new(0.0, 0.0, 10.0)) * DMat4::from_rotation_y(25f64.to_radians());
        let p = View { view_to_world: turned, yfov: Some(0.8), ymag: 1.0, znear: 0.1, zfar: 1000.0 }
            .fit_depth(lo, hi);
        assert_eq!((p.znear, p.zfar), (0.1, 1000.0));
        // ... and with znear 0, a near plane before the rotated box's nearest corner.
        let p = View { znear: 0.0, ..p }.fit_depth(lo, hi);
        assert!(inside(&p, lo, hi) && p.znear > 7.0, "{p:?}");
        // The eye inside the box, znear 0, no far plane: a near plane 2^-32 of the box's far side.
        let within = DMat4::from_translation(DVec3::new(0.0, 0.0, 0.5));
        let p = View { view_to_world: within, yfov: Some(0.8), ymag: 1.0, znear: 0.0, zfar: f64::INFINITY }
            .fit_depth(lo, hi);
        assert!(p.znear > 0.0 && p.znear <= p.zfar * 2f64.powi(-31) && p.zfar > 1.5 && p.zfar < 1.6, "{p:?}");
        // A given znear of 1e-12 five units from the box is raised to 2^-32 of the box's far side.
        let tiny = View { view_to_world: eye, yfov: Some(0.8), ymag: 1.0, znear: 1e-12, zfar: f64::INFINITY }
            .fit_depth(lo, hi);
        assert!(tiny.znear >= tiny.zfar * 2f64.powi(-32) && inside(&tiny, lo, hi), "{tiny:?}");
        // A moved camera (refit): 30 degrees off the box's direction, the whole box between the planes.
        let from = DVec3::new(8.0 * 30f64.to_radians().sin(), 0.0, 8.0 * 30f64.to_radians().cos());
        let moved = DMat4::from_translation(from);
        let r = View { view_to_world: moved, yfov: Some(1.2), ymag: 1.0, znear: 0.1, zfar: 100.0 }
            .refit_depth(lo, hi);
        assert!(inside(&r, lo, hi), "{r:?}");
    }

    #[test]
    fn an_infinite_far_plane_and_tiny_scenes_project_within_f32() {
        let eye = DMat4::look_at_rh(DVec3::new(0.0, 0.0, 5.0), DVec3::ZERO, DVec3::Y).inverse();
        let v = View { view_to_world: eye, yfov: Some(0.8), ymag: 1.0, znear: 0.1, zfar: f64::INFINITY };
        assert!(v.check().is_ok());
        let vp = v.view_proj(1.0);
        let depth = |vp: DMat4, z: f64| {
            let c = vp * glam::DVec4::new(0.0, 0.0, z, 1.0);
            c.z / c.w
        };
        assert!((depth(vp, 4.9) - 1.0).abs() < 1e-9, "the near plane maps to 1");
        assert!(depth(vp, 0.0) < depth(vp, 4.0) && depth(vp, -1e10) > 0.0, "decreasing, > 0 to 2^40 znear");
        // A scene 1e-30 across, seen from 5e-30: clip coordinates about 1, not below f32's range.
        let tiny = View {
            view_to_world: DMat4::look_at_rh(DVec3::new(0.0, 0.0, 5e-30), DVec3::ZERO, DVec3::Y).inverse(),
            yfov: Some(0.8),
            ymag: 1.0,
            znear: 1e-31,
            zfar: 1e-29,
        };
        let c = tiny.view_proj(1.0) * glam::DVec4::new(1e-30, 0.0, 0.0, 1.0);
        assert!(c.abs().max_element() > 1e-3 && c.abs().max_element() < 1e3, "{c}");
        // A far plane of f32::MAX (a stand-in for none) keeps the camera's near plane (it once pushed
        // it past the scene), and every corner of the box still projects within the depth range.
        let huge = View { zfar: f32::MAX as f64, ..v };
        let fitted = huge.fit_depth(DVec3::splat(-1.0), DVec3::splat(1.0));
        assert!(fitted.check().is_ok(), "{fitted:?}");
        assert_eq!(fitted.znear, 0.1, "{fitted:?}");
        let vp = fitted.view_proj(1.0);
        let vp_raw = huge.view_proj(1.0);
        for m in [vp, vp_raw] {
            for z in [-1.0, 1.0] {
                let d = depth(m, z);
                assert!(d > 0.0 && d < 1.0 && d.is_finite(), "{z}: {d}");
            }
            assert!(m.as_mat4().is_finite());
        }
        // A field of view of 5e-9 (a focal factor of about 2^28.6) with a near plane of 2^-110, over a
        // scene 2^-100 away: the matrix stays within f32, and the scene's centre projects to the
        // image's centre with a depth of about 2^-10.
        let narrow = View {
            view_to_world: DMat4::look_at_rh(DVec3::new(0.0, 0.0, 2f64.powi(-100)), DVec3::ZERO, DVec3::Y)
                .inverse(),
            yfov: Some(5e-9),
            ymag: 1.0,
            znear: 2f64.powi(-110),
            zfar: f64::INFINITY,
        };
        let m = narrow.view_proj(1.0);
        assert!(m.as_mat4().is_finite(), "{m}");
        let c = m.as_mat4() * glam::Vec4::new(0.0, 0.0, 0.0, 1.0);
        assert!(c.is_finite() && c.w > 0.0, "{c}");
        let (x, y, z) = (c.x / c.w, c.y / c.w, c.z / c.w);
        assert!(x.abs() < 1e-6 && y.abs() < 1e-6 && (z - 2f32.powi(-10)).abs() < 1e-6, "{c}");
        // Bad projections are refused.
        assert!(View { znear: 0.0, ..v }.check().is_err());
        assert!(View { yfov: None, zfar: f64::INFINITY, ..v }.check().is_err());
    }

    #[test]
    fn depth_is_reversed_and_resolves_close_faces_with_a_tiny_near_plane() {
        // znear = 1e-6, the cube's faces 5 units away: two points 1e-5 apart in depth must get
        // different f32 depths, in the right order (nearer = larger).
        let eye = DMat4::look_at_rh(DVec3::new(0.0, 0.0, 5.0), DVec3::ZERO, DVec3::Y).inverse();
        let v = View { view_to_world: eye, yfov: Some(0.8), ymag: 1.0, znear: 1e-6, zfar: 100.0 };
        let vp = v.view_proj(1.0);
        let depth = |z: f64| {
            let c = vp * glam::DVec4::new(0.0, 0.0, z, 1.0);
            (c.z / c.w) as f32
        };
        let (front, behind) = (depth(1.0), depth(1.0 - 1e-5));
        assert!(front > behind, "nearer must be greater: {front} against {behind}");
        assert!((depth(5.0 - 1e-6) - 1.0).abs() < 1e-3, "the near plane maps to 1");
        // The far plane cuts by depth (the raster shaders discard depths below znear / zfar): the box's
        // far side, 6 away, is kept, and a point 150 away is cut.
        let far_cut = v.far_cut();
        assert!(depth(-1.0) > far_cut, "the box lies before the far plane");
        assert!(depth(-145.0) < far_cut, "a point beyond the far plane is cut");
    }
}
