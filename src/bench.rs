//! `vkphong bench`: throughput of the lighting kernel on the synthetic G-buffer, with the plain
//! baseline kernel and the copy (roofline) kernel measured in the same process for comparison.
//!
//! Every figure is a median over `repeat` runs after a warm-up run (which pays pipeline compilation and
//! lavapipe's just-in-time code generation).

use std::sync::Arc;

use ash::vk;
use serde::Serialize;

use crate::engine::{Engine, ShadeOptions};
use crate::error::{Error, Result, VkContext};
use crate::gbuffer::GBuffer;
use crate::gpu::{
    Buffer, Commands, ComputePipeline, DescriptorPool, DescriptorSetLayout, Device, Location, PipelineLayout,
    ShaderModule, SpecData, TexelView, Timestamps,
};
use crate::model::{Light, Scene};
use crate::shade::layout::{self, BufferEncoding};

/// Median of a list (the mean of the two middle values for even lengths); 0 for an empty list.
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let k = s.len() / 2;
    if s.len() % 2 == 0 {
        0.5 * (s[k - 1] + s[k])
    } else {
        s[k]
    }
}

/// One row of the benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    /// Point lights.
    pub point_lights: usize,
    /// Directional lights.
    pub directional_lights: usize,
    /// Pixels of the G-buffer.
    pub pixels: u64,
    /// Median kernel time (GPU timestamps), ms.
    pub kernel_ms: f64,
    /// Median upload time, ms.
    pub upload_ms: f64,
    /// Median readback time, ms.
    pub readback_ms: f64,
    /// Median end-to-end time (upload + kernel + readback + submission), ms.
    pub total_ms: f64,
    /// Share of the end-to-end time spent in upload plus readback.
    pub transfer_share: f64,
    /// Mpixel/s of kernel time.
    pub mpixels_per_s: f64,
    /// Million light evaluations (pixels x lights) per second of kernel time.
    pub mevals_per_s: f64,
    /// Every kernel time measured, ms.
    pub kernel_samples_ms: Vec<f64>,
    /// Host time creating this row's lighting pipelines ([`Engine::prepare`], and any the warm-up run
    /// created, as when culling does not pay), ms: 0 where an earlier row already created them.
    pub pipelines_ms: f64,
    /// Kernel time of the warm-up run, ms. On lavapipe it includes compiling the kernel at its first
    /// dispatch (or loading it from Mesa's shader cache).
    pub first_kernel_ms: f64,
    /// Median kernel time of the plain baseline kernel, ms (with `--baseline`).
    pub baseline_kernel_ms: Option<f64>,
    /// Baseline kernel time over vkphong's kernel time.
    pub baseline_speedup: Option<f64>,
    /// Median kernel time of the copy kernel, ms (with `--roofline`).
    pub copy_kernel_ms: Option<f64>,
    /// vkphong's kernel time over the copy kernel's.
    pub ratio_to_copy: Option<f64>,
    /// Whether this row's lights were baked into the pipeline (`ShadeOptions::light_data`).
    pub baked_lights: bool,
    /// Whether the material table was baked into the pipeline (`ShadeOptions::material_data`).
    pub baked_materials: bool,
    /// Whether x^alpha was computed by repeated squaring (baked integer shininess values).
    pub integer_power: bool,
}

/// A whole benchmark run.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Device name.
    pub device: String,
    /// Driver.
    pub driver: String,
    /// Width x height.
    pub size: [u32; 2],
    /// Precision, accuracy, encoding and specialisation of the measured kernel.
    pub variant: String,
    /// Runs per row after warm-up.
    pub repeat: usize,
    /// Rows.
    pub rows: Vec<BenchRow>,
}

/// Benchmark settings.
#[derive(Clone, Debug)]
pub struct BenchConfig {
    /// G-buffer size.
    pub size: [u32; 2],
    /// Point-light counts to measure (each row adds `directional` directional lights).
    pub lights: Vec<usize>,
    /// Directional lights per row.
    pub directional: usize,
    /// Runs per row.
    pub repeat: usize,
    /// Kernel options.
    pub options: ShadeOptions,
    /// Also run the plain baseline kernel.
    pub baseline: bool,
    /// Also run the copy kernel.
    pub roofline: bool,
}

/// Runs the benchmark. `progress` is called with a line after each measurement.
pub fn run(engine: &mut Engine, cfg: &BenchConfig, progress: &mut dyn FnMut(&str)) -> Result<BenchReport> {
    let [w, h] = cfg.size;
    let g = crate::synthetic::gbuffer(w, h);
    let repeat = cfg.repeat.max(1);
    let device = engine.device().clone();
    let mut simple = if cfg.baseline || cfg.roofline { Some(SimpleKernels::new(&device, &g)?) } else { None };
    let mut rows = Vec::new();
    for &n in &cfg.lights {
        let scene = crate::synthetic::scene(n, cfg.directional, w as f64 / h as f64);
        let t_prepare = std::time::Instant::now();
        let created = engine.prepare(&scene, &cfg.options)?;
        let prepare_ms = if created > 0 { t_prepare.elapsed().as_secs_f64() * 1e3 } else { 0.0 };
        // Warm-up: lavapipe compiles on first use.
        let warm_up = engine.shade(&g, &scene, &cfg.options)?;
        let pipelines_ms = prepare_ms + warm_up.timings.compile_ms;
        let first_kernel_ms = warm_up.timings.kernel_ms;
        if let Some(sk) = simple.as_mut() {
            if cfg.baseline {
                sk.setup_baseline(&scene)?;
                sk.run_baseline()?; // warm-up
            }
            if cfg.roofline {
                sk.run_copy()?;
            }
        }
        // The kernels run interleaved, so slow phases of a shared machine hit all of them alike.
        let mut k = Vec::new();
        let (mut up, mut rb, mut tot) = (Vec::new(), Vec::new(), Vec::new());
        let (mut base, mut copy) = (Vec::new(), Vec::new());
        let (mut baked_lights, mut baked_materials) = (false, None);
        for _ in 0..repeat {
            let out = engine.shade(&g, &scene, &cfg.options)?;
            baked_lights = out.baked_lights;
            baked_materials = out.baked_materials;
            k.push(out.timings.kernel_ms);
            up.push(out.timings.upload_ms);
            rb.push(out.timings.readback_ms);
            tot.push(out.timings.total_ms);
            if let Some(sk) = simple.as_mut() {
                if cfg.baseline {
                    base.push(sk.run_baseline()?);
                }
                if cfg.roofline {
                    copy.push(sk.run_copy()?);
                }
            }
        }
        let pixels = g.len() as u64;
        let lights = (n + cfg.directional) as f64;
        let kernel_ms = median(&k);
        let ratio = |other: &[f64]| {
            let r: Vec<f64> = k.iter().zip(other).map(|(a, b)| a / b).collect();
            median(&r)
        };
        let row = BenchRow {
            point_lights: n,
            directional_lights: cfg.directional,
            pixels,
            kernel_ms,
            upload_ms: median(&up),
            readback_ms: median(&rb),
            total_ms: median(&tot),
            transfer_share: (median(&up) + median(&rb)) / median(&tot).max(1e-9),
            mpixels_per_s: pixels as f64 / kernel_ms / 1e3,
            mevals_per_s: pixels as f64 * lights / kernel_ms / 1e3,
            baseline_kernel_ms: cfg.baseline.then(|| median(&base)),
            baseline_speedup: cfg.baseline.then(|| 1.0 / ratio(&base)),
            copy_kernel_ms: cfg.roofline.then(|| median(&copy)),
            ratio_to_copy: cfg.roofline.then(|| ratio(&copy)),
            kernel_samples_ms: k,
            pipelines_ms,
            first_kernel_ms,
            baked_lights,
            baked_materials: baked_materials.is_some(),
            integer_power: baked_materials == Some(true),
        };
        progress(&format!(
            "{n} point + {} directional lights: kernel {:.2} ms median, {:.1} M light-evals/s \
             (pipelines {:.0} ms, first dispatch {:.2} ms)",
            cfg.directional, row.kernel_ms, row.mevals_per_s, row.pipelines_ms, row.first_kernel_ms
        ));
        rows.push(row);
    }
    let o = &cfg.options;
    Ok(BenchReport {
        device: device.info().name.clone(),
        driver: device.info().driver.clone(),
        size: cfg.size,
        variant: format!(
            "{} {} {}{}{}{}",
            o.precision.name(),
            o.accuracy.name(),
            o.encoding.name(),
            if o.specialize { "" } else { " general" },
            match o.light_data {
                crate::shade::LightData::Uniform => String::new(),
                l => format!(" lights {}", l.name()),
            },
            match o.material_data {
                crate::shade::MaterialData::Table => String::new(),
                m => format!(" materials {}", m.name()),
            }
        ),
        repeat,
        rows,
    })
}

/// The plain baseline and copy kernels, on their own buffers.
struct SimpleKernels {
    timestamps: Option<Timestamps>,
    commands: Commands,
    baseline: Simple,
    copy: Simple,
    pos_view: TexelView,
    nrm_view: TexelView,
    frame: Buffer,
    lights: Option<Buffer>,
    light_count: u32,
    material_max: u32,
    materials: Buffer,
    position: Buffer,
    normal: Buffer,
    output: Buffer,
    extent: [u32; 2],
    device: Arc<Device>,
}

/// One plain kernel. Field order is drop order: the pool and pipeline before the layouts.
struct Simple {
    pool: DescriptorPool,
    pipeline: ComputePipeline,
    _module: ShaderModule,
    layout: PipelineLayout,
    set_layout: DescriptorSetLayout,
}

impl Simple {
    fn new(device: &Arc<Device>, name: &str, bindings: &[(u32, vk::DescriptorType)]) -> Result<Self> {
        let spirv = crate::shaders::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)
            .ok_or_else(|| Error::Usage(format!("no shader {name}")))?;
        let b: Vec<_> = bindings
            .iter()
            .map(|&(i, t)| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(i)
                    .descriptor_type(t)
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let set_layout = DescriptorSetLayout::new(
            device,
            &format!("bench {name} set layout"),
            &vk::DescriptorSetLayoutCreateInfo::default().bindings(&b),
        )?;
        let layout = PipelineLayout::new(
            device,
            &format!("bench {name} layout"),
            &[set_layout.raw()],
            vk::ShaderStageFlags::COMPUTE,
            layout::KERNEL_PUSH_BYTES,
        )?;
        let sizes = [
            vk::DescriptorPoolSize { ty: vk::DescriptorType::STORAGE_BUFFER, descriptor_count: 8 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_BUFFER, descriptor_count: 2 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_TEXEL_BUFFER, descriptor_count: 2 },
        ];
        let pool = DescriptorPool::new(
            device,
            &format!("bench {name} descriptors"),
            &vk::DescriptorPoolCreateInfo::default().max_sets(1).pool_sizes(&sizes),
        )?;
        let module = ShaderModule::new(device, name, spirv)?;
        let pipeline = ComputePipeline::new(device, name, &module, layout.raw(), &SpecData::default(), None)?;
        Ok(Simple { pool, pipeline, _module: module, layout, set_layout })
    }
}

impl SimpleKernels {
    /// The comparison kernels shade the whole G-buffer in one dispatch, with whole-buffer bindings:
    /// `--size` must fit the device's workgroup count, storage range and texel-buffer limits (the
    /// engine's own kernel splits into bands instead).
    fn check_limits(device: &Device, g: &GBuffer) -> Result<()> {
        let l = &device.info().limits;
        let groups = [g.width.div_ceil(8), g.height.div_ceil(8)];
        let checks = [
            (
                "workgroups along x",
                groups[0] as u64,
                l.max_workgroups[0] as u64,
                "maxComputeWorkGroupCount[0]",
            ),
            (
                "workgroups along y",
                groups[1] as u64,
                l.max_workgroups[1] as u64,
                "maxComputeWorkGroupCount[1]",
            ),
            ("bytes of one buffer", g.len() as u64 * 16, l.max_storage_range, "maxStorageBufferRange"),
            ("texels of one view", g.len() as u64, l.max_texel_elements, "maxTexelBufferElements"),
        ];
        for (what, value, limit, name) in checks {
            if value > limit {
                return Err(Error::Limit {
                    what: format!("--size for --baseline or --roofline: {what} (one dispatch)"),
                    value,
                    limit,
                    hint: format!(
                        " ({name}; without --baseline and --roofline any --size is shaded in bands)"
                    ),
                });
            }
        }
        Ok(())
    }

    fn new(device: &Arc<Device>, g: &GBuffer) -> Result<Self> {
        Self::check_limits(device, g)?;
        let s = vk::DescriptorType::STORAGE_BUFFER;
        let u = vk::DescriptorType::UNIFORM_BUFFER;
        let baseline = Simple::new(device, "baseline", &[(0, u), (1, s), (4, s), (5, s), (6, s), (8, s)])?;
        let t = vk::DescriptorType::UNIFORM_TEXEL_BUFFER;
        let copy = Simple::new(device, "copy", &[(5, t), (6, t), (8, s)])?;
        let (pos, nrm) = layout::encode_gbuffer(g, 0..g.height, BufferEncoding::F32, None)?;
        let usage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let in_usage = usage | vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER;
        let mut position =
            Buffer::new(device, "bench positions", pos.len() as u64, in_usage, Location::Upload)?;
        position.write(0, &pos)?;
        let mut normal = Buffer::new(device, "bench normals", nrm.len() as u64, in_usage, Location::Upload)?;
        normal.write(0, &nrm)?;
        let f = vk::Format::R32G32B32A32_SFLOAT;
        let pos_view =
            TexelView::new(device, "bench position texels", position.raw(), f, 0, pos.len() as u64)?;
        let nrm_view = TexelView::new(device, "bench normal texels", normal.raw(), f, 0, nrm.len() as u64)?;
        let output = Buffer::new(device, "bench output", g.len() as u64 * 16, usage, Location::Readback)?;
        let frame = Buffer::new(
            device,
            "bench frame",
            layout::frame_block_bytes(crate::shade::Precision::F32) as u64,
            vk::BufferUsageFlags::UNIFORM_BUFFER,
            Location::Upload,
        )?;
        let materials = Buffer::new(device, "bench materials", 48 * 1024, usage, Location::Upload)?;
        Ok(SimpleKernels {
            timestamps: Timestamps::new(device, 2)?,
            commands: Commands::new(device, "bench")?,
            baseline,
            copy,
            pos_view,
            nrm_view,
            frame,
            lights: None,
            light_count: 0,
            material_max: 0,
            materials,
            position,
            normal,
            output,
            extent: [g.width, g.height],
            device: device.clone(),
        })
    }

    fn run(&mut self, which: bool, light_count: u32, material_max: u32) -> Result<f64> {
        let k = if which { &self.baseline } else { &self.copy };
        let d = self.device.raw();
        // SAFETY: no set of the pool is in use (every submission was waited on).
        unsafe { d.reset_descriptor_pool(k.pool.raw(), vk::DescriptorPoolResetFlags::empty()) }
            .vk_context("vkResetDescriptorPool")?;
        let sl = [k.set_layout.raw()];
        // SAFETY: the pool was reset.
        let set = unsafe {
            d.allocate_descriptor_sets(
                &vk::DescriptorSetAllocateInfo::default().descriptor_pool(k.pool.raw()).set_layouts(&sl),
            )
        }
        .vk_context("vkAllocateDescriptorSets")?[0];
        self.device.set_name(set, if which { "bench baseline set" } else { "bench copy set" });
        let info =
            |b: &Buffer| [vk::DescriptorBufferInfo { buffer: b.raw(), offset: 0, range: vk::WHOLE_SIZE }];
        let (fi, mi, pi, ni, oi) = (
            info(&self.frame),
            info(&self.materials),
            info(&self.position),
            info(&self.normal),
            info(&self.output),
        );
        let li = self.lights.as_ref().map(info);
        let w = |b: u32, t: vk::DescriptorType| {
            vk::WriteDescriptorSet::default().dst_set(set).dst_binding(b).descriptor_type(t)
        };
        let s = vk::DescriptorType::STORAGE_BUFFER;
        let (pv, nv) = ([self.pos_view.raw()], [self.nrm_view.raw()]);
        let t = vk::DescriptorType::UNIFORM_TEXEL_BUFFER;
        let mut writes = vec![w(8, s).buffer_info(&oi)];
        if which {
            writes.push(w(5, s).buffer_info(&pi));
            writes.push(w(6, s).buffer_info(&ni));
        } else {
            writes.push(w(5, t).texel_buffer_view(&pv));
            writes.push(w(6, t).texel_buffer_view(&nv));
        }
        if which {
            writes.push(w(0, vk::DescriptorType::UNIFORM_BUFFER).buffer_info(&fi));
            writes.push(w(4, s).buffer_info(&mi));
            if let Some(li) = &li {
                writes.push(w(1, s).buffer_info(li));
            }
        }
        // SAFETY: writes target the new set; infos live until the call.
        unsafe { d.update_descriptor_sets(&writes, &[]) };
        let cmd = self.commands.begin()?;
        if let Some(ts) = &self.timestamps {
            ts.reset(cmd);
            ts.write(cmd, 0);
        }
        let [ew, eh] = self.extent;
        let push = layout::KernelPush {
            extent: [ew, eh],
            row_stride: ew,
            material_max,
            light_count,
            ..layout::KernelPush::default()
        };
        // SAFETY: `cmd` is recording; pipeline, layout and set belong together.
        unsafe { d.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, k.pipeline.raw()) };
        // SAFETY: `cmd` is recording; the set was allocated with this pipeline layout's set layout.
        unsafe {
            d.cmd_bind_descriptor_sets(cmd, vk::PipelineBindPoint::COMPUTE, k.layout.raw(), 0, &[set], &[])
        };
        // SAFETY: KERNEL_PUSH_BYTES, the layout's whole push-constant range.
        unsafe {
            d.cmd_push_constants(
                cmd,
                k.layout.raw(),
                vk::ShaderStageFlags::COMPUTE,
                0,
                bytemuck::bytes_of(&push),
            )
        };
        // SAFETY: `check_limits` held the G-buffer to the device's workgroup counts.
        unsafe { d.cmd_dispatch(cmd, ew.div_ceil(8), eh.div_ceil(8), 1) };
        if let Some(ts) = &self.timestamps {
            ts.write(cmd, 1);
        }
        self.commands.submit_and_wait("a benchmark kernel")?;
        match &self.timestamps {
            Some(ts) => {
                let t = ts.read_ns(2)?;
                Ok((t[1] - t[0]) * 1e-6)
            }
            None => Ok(f64::NAN),
        }
    }

    fn setup_baseline(&mut self, scene: &Scene) -> Result<()> {
        let scene = scene.resolved();
        let mut data: Vec<f32> = Vec::new();
        let mut count = 0u32;
        for l in &scene.lights {
            let (pos, kind, d, s, a) = match l {
                Light::Point(p) => (p.position, 0.0, p.diffuse, p.specular, p.attenuation),
                Light::Directional(dl) => (
                    -crate::model::unit_direction(dl.direction),
                    1.0,
                    dl.diffuse,
                    dl.specular,
                    crate::model::Attenuation::NONE,
                ),
                _ => continue,
            };
            data.extend([pos.x, pos.y, pos.z, kind].map(|v| v as f32));
            data.extend([d.x, d.y, d.z, 0.0].map(|v| v as f32));
            data.extend([s.x, s.y, s.z, 0.0].map(|v| v as f32));
            data.extend([a.a, a.b, a.c, 0.0].map(|v| v as f32));
            count += 1;
        }
        let bytes: &[u8] = bytemuck::cast_slice(&data);
        let mut lights = Buffer::new(
            &self.device,
            "bench baseline lights",
            bytes.len().max(64) as u64,
            vk::BufferUsageFlags::STORAGE_BUFFER,
            Location::Upload,
        )?;
        lights.write(0, bytes)?;
        self.lights = Some(lights);
        self.light_count = count;
        self.material_max = scene.materials.len() as u32 - 1;
        self.materials.write(0, &layout::pack_materials(&scene, crate::shade::Precision::F32))?;
        self.frame.write(
            0,
            &layout::pack_frame(
                scene.eye,
                None,
                (self.extent[0], self.extent[1]),
                crate::shade::Precision::F32,
            ),
        )?;
        Ok(())
    }

    fn run_baseline(&mut self) -> Result<f64> {
        let (c, m) = (self.light_count, self.material_max);
        self.run(true, c, m)
    }

    fn run_copy(&mut self) -> Result<f64> {
        self.run(false, 0, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::median;

    #[test]
    fn median_of_odd_and_even_lengths() {
        assert_eq!(median(&[]), 0.0);
        assert_eq!(median(&[3.0]), 3.0);
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        // Even lengths: the mean of the two middle values, not either of them.
        assert_eq!(median(&[2.0, 1.0]), 1.5);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    }
}
