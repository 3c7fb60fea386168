//! Criterion benchmarks of the foundation: graph build, geodesics, and one batch step.
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion};
use savn_sim::batch::{build_scenes, Batch, EpisodeSource};
use savn_sim::config::EnvConfig;
use savn_sim::episode::ClipPool;
use savn_sim::nav::NavGraph;
use savn_sim::resources::ClipBank;
use savn_sim::scene::generate::{generate, LayoutKind};

fn bench_nav(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 1, "bench").unwrap();
    let graph = NavGraph::build(&scene, &Default::default()).unwrap();
    c.bench_function("nav_graph_build", |b| {
        b.iter(|| NavGraph::build(&scene, &Default::default()).unwrap())
    });
    c.bench_function("geodesic_from", |b| b.iter(|| graph.geodesic_from(0)));
}

fn bench_batch(c: &mut Criterion) {
    for threads in [1usize, 2] {
        let cfg = EnvConfig {
            num_threads: threads,
            sensors: vec!["pose".into()],
            ..EnvConfig::default()
        };
        let scenes = build_scenes(&cfg, "train").unwrap();
        let pool = EpisodeSource::Sample(ClipPool::uniform(10, 4));
        let mut batch = Batch::new(cfg, scenes, Arc::new(ClipBank::default()), pool, 64).unwrap();
        batch.reset(Some(0)).unwrap();
        // Turning in place never ends an episode: this is the steady-state step cost.
        let turn = vec![2i64; 64];
        c.bench_function(&format!("batch_step_64_envs_pose_{threads}_threads"), |b| {
            b.iter(|| batch.step(&turn).unwrap())
        });
    }
}

criterion_group!(benches, bench_nav, bench_batch);
criterion_main!(benches);
