//! Criterion benchmarks of the batch step (filled in as sensors land).
use criterion::{criterion_group, criterion_main, Criterion};

fn bench_nav(c: &mut Criterion) {
    let scene = savn_sim::scene::generate::generate(
        savn_sim::scene::generate::LayoutKind::Apartment,
        1,
        "bench",
    )
    .unwrap();
    let graph = savn_sim::nav::NavGraph::build(&scene, &Default::default()).unwrap();
    c.bench_function("nav_graph_build", |b| {
        b.iter(|| savn_sim::nav::NavGraph::build(&scene, &Default::default()).unwrap())
    });
    c.bench_function("geodesic_from", |b| b.iter(|| graph.geodesic_from(0)));
}

criterion_group!(benches, bench_nav);
criterion_main!(benches);
