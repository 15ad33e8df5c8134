// Scratch probe: kernel time of variants of the synthetic scene (not part of the test suite).
use vkphong::*;
fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let points: usize = args[1].parse()?;
    let mats: usize = args[2].parse()?;
    let acc = SpecularAccuracy::parse(&args[3]).unwrap();
    let reps: usize = args[4].parse()?;
    let (w, h) = (args.get(5).map(|s| s.parse().unwrap()).unwrap_or(1920u32), args.get(6).map(|s| s.parse().unwrap()).unwrap_or(1080u32));
    let mut g = synthetic::gbuffer(w, h);
    let mut scene = synthetic::scene(points, 0, w as f64 / h as f64);
    scene.materials.truncate(mats);
    for m in g.material.iter_mut() { *m %= mats as u32; }
    let mut engine = Engine::new(&DeviceOptions::default())?;
    let opts = ShadeOptions { accuracy: acc, ..Default::default() };
    engine.shade(&g, &scene, &opts)?;
    let mut t = vec![];
    for _ in 0..reps { t.push(engine.shade(&g, &scene, &opts)?.timings.kernel_ms); }
    t.sort_by(|a, b| a.total_cmp(b));
    println!("points {points} mats {mats} {acc:?}: kernel ms sorted {:?}", t.iter().map(|x| (x * 10.0).round() / 10.0).collect::<Vec<_>>());
    Ok(())
}
