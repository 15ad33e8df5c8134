use vkphong::*;
fn main() -> anyhow::Result<()> {
    let (w, h) = (std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(320u32), 180u32);
    let lights: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(8);
    let g = synthetic::gbuffer(w, h);
    let scene = synthetic::scene(lights, 1, w as f64 / h as f64);
    let mut engine = Engine::new(&DeviceOptions {
        validation: Some(true),
        synchronization_validation: true,
        ..Default::default()
    })?;
    println!("device: {}", engine.device().info().name);
    let t = std::time::Instant::now();
    let out = engine.shade(&g, &scene, &ShadeOptions::default())?;
    println!(
        "shade: {:?} timings {:?} bands {} chunks {} dispatches {}",
        t.elapsed(),
        out.timings,
        out.bands,
        out.chunks,
        out.dispatches
    );
    let r = reference::shade(&g, &scene);
    let s = metrics::compare(&out.pixels, &r);
    println!("{s:#?}");
    println!("validation: {:?}", engine.device().validation_messages());
    Ok(())
}
