//! Criterion benchmark of the RGB-D renderer: one frame (rgb + depth + semantic) from every
//! (node, heading) pose of a typical generated apartment, at 64x64 and 128x128, one thread.
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use savn_sim::nav::{heading_angle, NavGraph};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::vision::{Camera, Frame, RenderScratch, Renderer, VisionConfig, VisionScene};

fn bench_render(c: &mut Criterion) {
    let scene = generate(LayoutKind::Apartment, 1, "bench").unwrap();
    let graph = NavGraph::build(&scene, &Default::default()).unwrap();
    let vs = VisionScene::new(&scene);
    let poses: Vec<Camera> = (0..graph.num_nodes() as u32)
        .flat_map(|n| (0..4u8).map(move |h| (n, h)))
        .map(|(n, h)| Camera {
            position: graph.position(n),
            z: 1.5,
            heading: heading_angle(h),
        })
        .collect();
    let mut group = c.benchmark_group("vision");
    group.throughput(Throughput::Elements(poses.len() as u64));
    for res in [64usize, 128] {
        let cfg = VisionConfig {
            width: res,
            height: res,
            ..Default::default()
        };
        let r = Renderer::new(&cfg).unwrap();
        let mut scratch = RenderScratch::default();
        let mut frame = Frame::new(res, res);
        group.bench_function(format!("rgbd_{res}x{res}_all_poses"), |b| {
            b.iter(|| {
                for cam in &poses {
                    r.render(&vs, cam, &mut scratch, &mut frame.view_mut())
                        .unwrap();
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
