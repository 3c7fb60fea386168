//! Where a never-heard source's time goes: image sources, edge paths, the ray-traced tail,
//! and the arrivals at one receiver, for sources on several nodes of a generated apartment.
//!
//! `RAYON_NUM_THREADS=1 cargo run --release -p savn-sim --example cold_source [SEED] [SOURCES]`
//! (one core, as issue #10's target states; also a small input for `valgrind --tool=callgrind`;
//! `SPLIT=0` traces without the rays sent through walls; `BAKE_DIR=DIR` also bakes the scene
//! there (once) and times `SourceTrace::from_bake`, what a never-heard source costs when baked).
use std::sync::Arc;
use std::time::Instant;

use savn_sim::acoustics::bake::{BakeWriter, BakedScene};
use savn_sim::acoustics::engine::{SceneAcoustics, SourceTrace};
use savn_sim::acoustics::ism::ImageTree;
use savn_sim::acoustics::paths::EdgePaths;
use savn_sim::acoustics::raytrace::{trace, TraceParams, TRANSMIT_SPLIT};
use savn_sim::acoustics::{ear_receivers, AudioConfig, SPEED_OF_SOUND};
use savn_sim::episode::Source;
use savn_sim::nav::{NavConfig, NavGraph};
use savn_sim::resources::SceneEntry;
use savn_sim::scene::generate::{generate, LayoutKind};

fn main() {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("usage: cold_source [SEED] [SOURCES]"))
        .collect();
    let seed = args.first().copied().unwrap_or(0);
    let sources = args.get(1).copied().unwrap_or(5) as u32;
    let scene = generate(LayoutKind::Apartment, seed, "cold").expect("scene");
    let graph = NavGraph::build(&scene, &NavConfig::default()).expect("graph");
    let cfg = AudioConfig::default();
    let n = graph.num_nodes() as u32;
    let receivers = ear_receivers(&graph, cfg.ear_height);
    let t = Instant::now();
    let sa = SceneAcoustics::new(&scene, receivers);
    let scene_ms = t.elapsed().as_secs_f64() * 1e3;
    let split = std::env::var("SPLIT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(TRANSMIT_SPLIT);
    let params = TraceParams::from_config(&cfg, split);
    let (mut ism, mut edges, mut rays, mut arr, mut whole) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    for k in 0..sources {
        let node = (k * n / sources.max(1) + 3) % n;
        let src = Source::on_node(&graph, node, 1.5, 0, 0).position;
        let t = Instant::now();
        let tree = ImageTree::new(
            &sa.geom,
            &sa.vis,
            src,
            cfg.ism_order,
            SPEED_OF_SOUND * cfg.rir_seconds,
        )
        .expect("not interrupted");
        ism += ms(t);
        let t = Instant::now();
        let e = EdgePaths::new(&sa.geom, src, cfg.ear_height);
        edges += ms(t);
        let t = Instant::now();
        let h = trace(&sa.geom, src, &sa.receivers, &params).expect("not interrupted");
        rays += ms(t);
        std::hint::black_box((&tree, &e, &h));
        let t = Instant::now();
        let st = SourceTrace::new(&sa, &cfg, src).expect("not interrupted");
        let rcv = sa.receivers[((node + n / 2) % n) as usize];
        whole += ms(t);
        let t = Instant::now();
        std::hint::black_box(st.arrivals(&sa, rcv));
        arr += ms(t);
    }
    let m = f64::from(sources.max(1));
    println!(
        "apartment seed {seed}: {n} receivers, {} panels, {} boxes; scene setup {scene_ms:.1} ms",
        sa.geom.panels.len(),
        sa.geom.boxes.len()
    );
    println!(
        "per source (mean of {sources}): image sources {:.2} ms, edge paths {:.2} ms, \
         ray trace {:.2} ms; SourceTrace::new {:.2} ms, arrivals at one receiver {:.3} ms",
        ism / m,
        edges / m,
        rays / m,
        whole / m,
        arr / m
    );
    let Ok(dir) = std::env::var("BAKE_DIR") else {
        return;
    };
    let dir = std::path::PathBuf::from(dir);
    let entry = Arc::new(SceneEntry { scene, graph });
    let t = Instant::now();
    let mut w = BakeWriter::new(entry.clone(), &cfg, 1.5, &dir).expect("bake writer");
    let baked_now = !w.existed();
    while w.step(16).expect("not interrupted") > 0 {}
    let path = w.finish().expect("bake");
    if baked_now {
        println!(
            "baked {n} sources in {:.1} s ({:.1} ms per source), {:.1} MiB: {}",
            ms(t) / 1e3,
            ms(t) / f64::from(n),
            std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) as f64 / 1048576.0,
            path.display()
        );
    }
    let store = Arc::new(
        BakedScene::open(&entry, &sa, &cfg, 1.5, &dir)
            .expect("open")
            .expect("the bake just written"),
    );
    let (mut from_bake, mut arr_b, mut tail) = (0.0, 0.0, 0.0);
    for k in 0..sources {
        let node = (k * n / sources.max(1) + 3) % n;
        let src = Source::on_node(&entry.graph, node, 1.5, 0, 0).position;
        let t = Instant::now();
        let i = store.source_index(src).expect("a node source");
        let st = SourceTrace::from_bake(&sa, &cfg, src, store.clone(), i).expect("from bake");
        from_bake += ms(t);
        let r = ((node + n / 2) % n) as usize;
        let t = Instant::now();
        std::hint::black_box(st.arrivals(&sa, sa.receivers[r]));
        arr_b += ms(t);
        let t = Instant::now();
        std::hint::black_box(st.hist.receiver(r));
        tail += ms(t);
    }
    println!(
        "baked, per source (mean of {sources}): SourceTrace::from_bake {:.3} ms, arrivals at \
         one receiver {:.3} ms, its tail histogram {:.3} ms",
        from_bake / m,
        arr_b / m,
        tail / m
    );
}
