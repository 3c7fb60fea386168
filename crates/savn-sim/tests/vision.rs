//! Renderer tests against analytic cases and an independent brute-force 3-D ray caster.

use std::sync::Arc;

use savn_sim::config::EnvConfig;
use savn_sim::episode::Episode;
use savn_sim::nav::{NavGraph, Pose};
use savn_sim::resources::{ClipBank, Resources, SceneEntry};
use savn_sim::scene::generate::{generate, LayoutKind};
use savn_sim::scene::{FurnitureBox, Opening, Room, RoomType, Scene, Wall};
use savn_sim::sensors::{SensorContext, SensorGroup, SensorOut};
use savn_sim::vision::{
    semantic_class, Camera, Frame, RenderScratch, Renderer, VisionConfig, VisionScene,
    SEMANTIC_CLASSES,
};
use savn_sim::SimError;

const CLASS_WALL: u8 = 1;
const CLASS_FLOOR: u8 = 2;
const CLASS_CEILING: u8 = 3;
const CLASS_LINTEL: u8 = 4;

fn render(scene: &Scene, cfg: &VisionConfig, cam: Camera) -> Frame {
    let r = Renderer::new(cfg).unwrap();
    let vs = VisionScene::new(scene);
    let mut f = Frame::new(cfg.width, cfg.height);
    r.render(&vs, &cam, &mut RenderScratch::default(), &mut f.view_mut())
        .unwrap();
    f
}

fn cfg(w: usize, h: usize) -> VisionConfig {
    VisionConfig {
        width: w,
        height: h,
        ..Default::default()
    }
}

/// A 6 x 6 x 2.5 m room with extra boxes.
fn room_with(boxes: Vec<FurnitureBox>) -> Scene {
    let c = [[0.0, 0.0], [6.0, 0.0], [6.0, 6.0], [0.0, 6.0]];
    let walls = (0..4)
        .map(|i| Wall {
            a: c[i],
            b: c[(i + 1) % 4],
            height: 2.5,
            material: "plaster".into(),
        })
        .collect();
    let rooms = vec![Room {
        name: "r".into(),
        kind: RoomType::LivingRoom,
        min: [0.0, 0.0],
        max: [6.0, 6.0],
        floor_material: "wood_floor".into(),
    }];
    Scene::new(
        "t",
        "test",
        2.5,
        "ceiling_plaster",
        walls,
        vec![],
        boxes,
        rooms,
        vec![],
    )
    .unwrap()
}

fn bx(label: &str, min: [f64; 2], max: [f64; 2], height: f64) -> FurnitureBox {
    FurnitureBox {
        label: label.into(),
        min,
        max,
        height,
        material: "wood".into(),
    }
}

#[test]
fn facing_a_wall_every_pixel_reads_the_planar_distance() {
    // Camera at (3, 1) facing +y: the far wall y = 6 is 5 m away along the view axis.
    let scene = Scene::shoebox(6.0, 6.0, 2.5, 0.2, 0.0).unwrap();
    for (w, h, hfov) in [(64, 64, 90.0), (128, 96, 90.0), (65, 33, 60.0)] {
        let c = VisionConfig {
            hfov_deg: hfov,
            ..cfg(w, h)
        };
        let f = render(
            &scene,
            &c,
            Camera {
                position: [3.0, 1.0],
                z: 1.5,
                heading: 0.0,
            },
        );
        let r = Renderer::new(&c).unwrap();
        let mut checked = 0;
        for j in 0..h {
            for i in 0..w {
                let [a, s, _] = r.pixel_ray(i, j);
                // Pixel at horizontal angle atan(a): its ray meets the wall y = 6 at x = 3 + 5a,
                // height 1.5 + 5s; inside the wall's rectangle the depth is 5 whatever the angle.
                let (x, z) = (3.0 + 5.0 * a, 1.5 + 5.0 * s);
                let inside = (0.01..5.99).contains(&x) && (0.01..2.49).contains(&z);
                if inside {
                    let d = f.depth[j * w + i];
                    assert!(
                        (d - 5.0).abs() < 1e-4,
                        "{w}x{h} pixel ({i}, {j}) at {:.1} deg reads {d}",
                        a.atan().to_degrees()
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > w * h / 8, "{w}x{h}: only {checked} wall pixels");
        // Centre pixel (odd sizes have an exact centre).
        let d = f.depth[(h / 2) * w + w / 2];
        assert!((d - 5.0).abs() < 1e-4, "centre reads {d}");
    }
}

#[test]
fn floor_and_ceiling_depth_follow_the_horizon() {
    let scene = Scene::shoebox(20.0, 20.0, 3.0, 0.2, 0.0).unwrap();
    let c = cfg(64, 64);
    let f = render(
        &scene,
        &c,
        Camera {
            position: [10.0, 10.0],
            z: 1.2,
            heading: 0.7,
        },
    );
    let r = Renderer::new(&c).unwrap();
    // The bottom row sees the floor at planar depth z / |slope|; the top row the ceiling.
    let s_bot = r.pixel_ray(0, 63)[1];
    let s_top = r.pixel_ray(0, 0)[1];
    for i in 0..64 {
        let d = f.depth[63 * 64 + i];
        assert!((d as f64 - 1.2 / -s_bot).abs() < 1e-4, "floor {d}");
        assert_eq!(f.semantic[63 * 64 + i], CLASS_FLOOR);
        let d = f.depth[i];
        assert!((d as f64 - 1.8 / s_top).abs() < 1e-4, "ceiling {d}");
        assert_eq!(f.semantic[i], CLASS_CEILING);
    }
}

#[test]
fn a_box_occludes_the_wall_and_turning_shows_the_other_side() {
    let label = "wardrobe";
    let scene = room_with(vec![bx(label, [2.5, 3.0], [3.5, 3.5], 2.0)]);
    let c = cfg(65, 65);
    let centre = 32 * 65 + 32;
    let cam = |heading| Camera {
        position: [3.0, 1.0],
        z: 1.5,
        heading,
    };
    let front = render(&scene, &c, cam(0.0));
    assert!((front.depth[centre] - 2.0).abs() < 1e-4);
    assert_eq!(front.semantic[centre], semantic_class(label));
    // Without the box the same pixel sees the wall 5 m away.
    let empty = render(&room_with(vec![]), &c, cam(0.0));
    assert!((empty.depth[centre] - 5.0).abs() < 1e-4);
    assert_eq!(empty.semantic[centre], CLASS_WALL);
    assert_ne!(front.rgb, empty.rgb);
    // Turned around: the south wall, 1 m away, and no box anywhere in view.
    let back = render(&scene, &c, cam(std::f64::consts::PI));
    assert!((back.depth[centre] - 1.0).abs() < 1e-4);
    assert!(back.semantic.iter().all(|&s| s != semantic_class(label)));
    // Turned left (heading pi/2 faces -x): the west wall 3 m away.
    let left = render(&scene, &c, cam(std::f64::consts::FRAC_PI_2));
    assert!((left.depth[centre] - 3.0).abs() < 1e-4);
}

#[test]
fn a_low_box_shows_its_top_and_what_is_behind_it() {
    let label = "coffee_table";
    let scene = room_with(vec![bx(label, [2.0, 3.0], [4.0, 4.0], 0.5)]);
    let (w, h) = (65, 65);
    let c = cfg(w, h);
    let f = render(
        &scene,
        &c,
        Camera {
            position: [3.0, 1.0],
            z: 1.5,
            heading: 0.0,
        },
    );
    let r = Renderer::new(&c).unwrap();
    let col = w / 2;
    let mut seen = [false; 3];
    for j in 0..h {
        let s = r.pixel_ray(col, j)[1];
        let d = f.depth[j * w + col] as f64;
        let sem = f.semantic[j * w + col];
        // Expected first hit along this pixel's ray, worked out by hand.
        let z_front = 1.5 + 2.0 * s; // at the box's front face (y = 3)
        let t_top = if s < 0.0 { -1.0 / s } else { f64::INFINITY }; // top plane z = 0.5
        let z_wall = 1.5 + 5.0 * s;
        let (want_d, want_sem) = if (0.0..0.5).contains(&z_front) {
            seen[0] = true;
            (2.0, semantic_class(label))
        } else if (2.0..=3.0).contains(&t_top) {
            seen[1] = true;
            (t_top, semantic_class(label))
        } else if (0.0..2.5).contains(&z_wall) {
            seen[2] = true;
            (5.0, CLASS_WALL)
        } else if s < 0.0 {
            (-1.5 / s, CLASS_FLOOR)
        } else {
            (1.0 / s, CLASS_CEILING)
        };
        assert!(
            (d - want_d).abs() < 1e-4 && sem == want_sem,
            "row {j}: got {d} {sem}, expected {want_d} {want_sem}"
        );
    }
    assert_eq!(
        seen, [true; 3],
        "front face, top and wall behind all in view"
    );
}

#[test]
fn doors_are_gaps_with_a_lintel() {
    // Two rooms split by a wall at y = 3 with a 1 m door (lintel from 2.0 m to the ceiling).
    let mut scene = room_with(vec![]);
    scene.walls.push(Wall {
        a: [0.0, 3.0],
        b: [2.5, 3.0],
        height: 2.5,
        material: "drywall".into(),
    });
    scene.walls.push(Wall {
        a: [3.5, 3.0],
        b: [6.0, 3.0],
        height: 2.5,
        material: "drywall".into(),
    });
    scene.openings.push(Opening {
        a: [2.5, 3.0],
        b: [3.5, 3.0],
        height: 2.0,
        material: "drywall".into(),
    });
    scene.validate().unwrap();
    let (w, h) = (65, 65);
    let c = cfg(w, h);
    let f = render(
        &scene,
        &c,
        Camera {
            position: [3.0, 1.0],
            z: 1.5,
            heading: 0.0,
        },
    );
    let r = Renderer::new(&c).unwrap();
    let col = w / 2;
    let (mut lintel, mut through) = (0, 0);
    for j in 0..h {
        let s = r.pixel_ray(col, j)[1];
        let z_door = 1.5 + 2.0 * s;
        let (d, sem) = (f.depth[j * w + col], f.semantic[j * w + col]);
        if (2.0..2.5).contains(&z_door) {
            assert_eq!(sem, CLASS_LINTEL, "row {j}");
            assert!((d - 2.0).abs() < 1e-4);
            lintel += 1;
        } else if (0.0..2.0).contains(&z_door) && (0.0..2.5).contains(&(1.5 + 5.0 * s)) {
            // Through the door: the far wall of the next room.
            assert_eq!(sem, CLASS_WALL, "row {j}");
            assert!((d - 5.0).abs() < 1e-4);
            through += 1;
        }
    }
    assert!(lintel > 0 && through > 0);
    // A column beside the door sees the dividing wall at 2 m over its whole height.
    let i = 4; // far left column: ray x offset ~ -1.9 m at 2 m, inside the wall [0, 2.5]
    let j = h / 2;
    assert_eq!(f.semantic[j * w + i], CLASS_WALL);
    assert!((f.depth[j * w + i] - 2.0).abs() < 1e-4);
}

/// Independent reference: brute-force 3-D ray cast of pixel (i, j) against every surface.
fn cast(scene: &Scene, cam: &Camera, ray: [f64; 3]) -> (f64, u8) {
    let (sh, ch) = cam.heading.sin_cos();
    let fwd = [-sh, ch];
    let right = [ch, sh];
    let d = [
        fwd[0] + ray[0] * right[0],
        fwd[1] + ray[0] * right[1],
        ray[1],
    ];
    let o = [cam.position[0], cam.position[1], cam.z];
    let mut best = (f64::INFINITY, 0u8);
    let mut consider = |t: f64, class: u8| {
        if t > 1e-9 && t < best.0 {
            best = (t, class);
        }
    };
    // Vertical rectangle over segment a-b between z0 and z1.
    let vertical = |a: [f64; 2], b: [f64; 2], z0: f64, z1: f64| -> Option<f64> {
        let e = [b[0] - a[0], b[1] - a[1]];
        let den = d[0] * e[1] - d[1] * e[0];
        if den.abs() < 1e-12 {
            return None;
        }
        let ao = [a[0] - o[0], a[1] - o[1]];
        let t = (ao[0] * e[1] - ao[1] * e[0]) / den;
        let u = (ao[0] * d[1] - ao[1] * d[0]) / den;
        let z = o[2] + t * d[2];
        // Spans are (z0, z1]: a pixel centre exactly on a face's lower edge sees what is below.
        ((0.0..=1.0).contains(&u) && z > z0 && z <= z1).then_some(t)
    };
    for w in &scene.walls {
        if let Some(t) = vertical(w.a, w.b, 0.0, w.height) {
            consider(t, CLASS_WALL);
        }
    }
    for op in &scene.openings {
        if let Some(t) = vertical(op.a, op.b, op.height, scene.ceiling_height) {
            consider(t, CLASS_LINTEL);
        }
    }
    for b in &scene.boxes {
        let class = semantic_class(&b.label);
        let c = [b.min, [b.max[0], b.min[1]], b.max, [b.min[0], b.max[1]]];
        for k in 0..4 {
            if let Some(t) = vertical(c[k], c[(k + 1) % 4], 0.0, b.height) {
                consider(t, class);
            }
        }
        if d[2] < 0.0 && b.height < o[2] {
            let t = (b.height - o[2]) / d[2];
            let (x, y) = (o[0] + t * d[0], o[1] + t * d[1]);
            if x >= b.min[0] && x <= b.max[0] && y >= b.min[1] && y <= b.max[1] {
                consider(t, class);
            }
        }
    }
    if d[2] < 0.0 {
        consider(-o[2] / d[2], CLASS_FLOOR);
    } else if d[2] > 0.0 {
        consider((scene.ceiling_height - o[2]) / d[2], CLASS_CEILING);
    }
    best
}

#[test]
fn columns_match_an_independent_ray_cast_in_generated_scenes() {
    let mut pixels = 0usize;
    let mut bad = Vec::new();
    for (kind, seed) in [
        (LayoutKind::Apartment, 1),
        (LayoutKind::Apartment, 7),
        (LayoutKind::Office, 2),
        (LayoutKind::Hotel, 3),
    ] {
        let scene = generate(kind, seed, "t").unwrap();
        let graph = NavGraph::build(&scene, &Default::default()).unwrap();
        let vs = VisionScene::new(&scene);
        for (w, h) in [(64, 64), (33, 47)] {
            let c = cfg(w, h);
            let r = Renderer::new(&c).unwrap();
            let mut f = Frame::new(w, h);
            let mut scratch = RenderScratch::default();
            for k in 0..40 {
                let node = ((k * 7919) % graph.num_nodes()) as u32;
                let p = graph.position(node);
                let cam = Camera {
                    position: [p[0] + 0.05 * (k % 3) as f64, p[1] - 0.03 * (k % 5) as f64],
                    z: 1.5 - 0.1 * (k % 4) as f64,
                    heading: k as f64 * 0.61,
                };
                r.render(&vs, &cam, &mut scratch, &mut f.view_mut())
                    .unwrap();
                // The centre column and two others.
                for i in [w / 2, 3, w - 2] {
                    for j in 0..h {
                        let (t, class) = cast(&scene, &cam, r.pixel_ray(i, j));
                        let (d, sem) = (f.depth[j * w + i] as f64, f.semantic[j * w + i]);
                        pixels += 1;
                        if (d - t).abs() > 1e-4 * t.max(1.0) || sem != class {
                            bad.push(format!(
                                "{kind:?}/{seed} {w}x{h} pose {k} pixel ({i}, {j}): \
                                 got {d:.5} {sem}, cast {t:.5} {class}"
                            ));
                        }
                    }
                }
            }
        }
    }
    // Pixels whose ray grazes an edge or a corner may legitimately go either way.
    assert!(
        bad.len() * 10_000 <= pixels,
        "{} of {pixels} pixels differ, e.g. {:?}",
        bad.len(),
        &bad[..bad.len().min(5)]
    );
}

#[test]
fn identical_poses_render_identically_on_any_thread_count() {
    use rayon::prelude::*;
    let scene = generate(LayoutKind::Apartment, 4, "t").unwrap();
    let graph = NavGraph::build(&scene, &Default::default()).unwrap();
    let vs = VisionScene::new(&scene);
    let c = cfg(48, 40);
    let r = Renderer::new(&c).unwrap();
    let poses: Vec<Camera> = (0..graph.num_nodes() as u32)
        .flat_map(|n| (0..4).map(move |h| (n, h)))
        .map(|(n, h)| Camera {
            position: graph.position(n),
            z: 1.5,
            heading: savn_sim::nav::heading_angle(h),
        })
        .collect();
    let run = |threads: usize| -> Vec<Frame> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            poses
                .par_iter()
                .map_init(RenderScratch::default, |s, cam| {
                    let mut f = Frame::new(48, 40);
                    r.render(&vs, cam, s, &mut f.view_mut()).unwrap();
                    f
                })
                .collect()
        })
    };
    let a = run(1);
    let b = run(3);
    assert!(a == b, "frames differ between 1 and 3 threads");
    // A dirty scratch (reused in another order) changes nothing.
    let mut s = RenderScratch::default();
    let mut f = Frame::new(48, 40);
    for (k, cam) in poses.iter().enumerate().rev().step_by(17) {
        r.render(&vs, cam, &mut s, &mut f.view_mut()).unwrap();
        assert!(f == a[k], "pose {k} differs after a dirty scratch");
    }
    // Different poses give different frames.
    assert!(a[0] != a[1]);
}

#[test]
fn bad_input_gives_clear_errors() {
    let scene = Scene::shoebox(4.0, 4.0, 2.5, 0.2, 0.0).unwrap();
    let field_of = |e: SimError| match e {
        SimError::Vision { field, reason } => {
            assert!(reason.contains("expected"), "{reason}");
            field
        }
        other => panic!("expected a vision error, got {other}"),
    };
    let bad = |c: VisionConfig| field_of(Renderer::new(&c).unwrap_err());
    assert_eq!(bad(cfg(0, 64)), "width");
    assert_eq!(bad(cfg(64, 0)), "height");
    for fov in [0.0, -10.0, 180.0, 200.0, f64::INFINITY] {
        let c = VisionConfig {
            hfov_deg: fov,
            ..cfg(64, 64)
        };
        assert_eq!(bad(c), "hfov_deg");
    }
    // Camera above the ceiling: at render time and when sensors are built.
    let r = Renderer::new(&cfg(8, 8)).unwrap();
    let vs = VisionScene::new(&scene);
    let mut f = Frame::new(8, 8);
    for z in [2.6, 2.5, 0.0, -1.0, f64::NAN] {
        let cam = Camera {
            position: [2.0, 2.0],
            z,
            heading: 0.0,
        };
        let e = r
            .render(&vs, &cam, &mut RenderScratch::default(), &mut f.view_mut())
            .unwrap_err();
        assert_eq!(field_of(e), "camera_height");
    }
    let cam = Camera {
        position: [f64::NAN, 2.0],
        z: 1.5,
        heading: 0.0,
    };
    let e = r
        .render(&vs, &cam, &mut RenderScratch::default(), &mut f.view_mut())
        .unwrap_err();
    assert_eq!(field_of(e), "position");
    let res = resources(scene);
    let mut env = vision_env(&["rgb"]);
    env.vision.camera_height = 3.0;
    let e = SensorGroup::new(&env, &res).err().unwrap();
    assert!(e.to_string().contains("camera_height"), "{e}");
    env.vision.camera_height = 1.5;
    env.vision.hfov_deg = 180.0;
    env.sensors = vec!["depth".into()];
    assert!(SensorGroup::new(&env, &res).is_err());
}

fn vision_env(sensors: &[&str]) -> EnvConfig {
    EnvConfig {
        sensors: sensors.iter().map(|s| s.to_string()).collect(),
        ..EnvConfig::default()
    }
}

fn resources(scene: Scene) -> Resources {
    let graph = NavGraph::build(&scene, &Default::default()).unwrap();
    Resources {
        scenes: vec![Arc::new(SceneEntry { scene, graph })],
        bank: Arc::new(ClipBank::default()),
    }
}

#[test]
fn sensors_agree_with_the_renderer() {
    let scene = generate(LayoutKind::Apartment, 2, "t").unwrap();
    let res = resources(scene.clone());
    let mut env = vision_env(&["depth", "rgb", "semantic"]);
    env.vision.width = 40;
    env.vision.height = 30;
    env.vision.max_depth = 4.0;
    let group = SensorGroup::new(&env, &res).unwrap();
    let specs: Vec<_> = group.specs().cloned().collect();
    assert_eq!(specs[0].shape, vec![30, 40, 1]);
    assert_eq!(specs[1].shape, vec![30, 40, 3]);
    assert_eq!(specs[2].shape, vec![30, 40]);
    assert_eq!(specs[2].high as usize, SEMANTIC_CLASSES.len() - 1);
    let r = Renderer::new(&env.vision).unwrap();
    let vs = VisionScene::new(&scene);
    let entry = &res.scenes[0];
    let episode = no_sources(&scene.id);
    let n = entry.graph.num_nodes() as u32;
    let mut scratch = group.new_scratch();
    for (k, node) in [0, n / 3, n / 2, n - 1].into_iter().enumerate() {
        let pose = Pose {
            node,
            heading: (k % 4) as u8,
        };
        let ctx = SensorContext {
            scene_index: 0,
            scene: entry,
            episode: &episode,
            pose,
            step: k as u32,
        };
        let mut want = Frame::new(40, 30);
        let cam = Camera {
            position: ctx.position(),
            z: 1.5,
            heading: ctx.heading_rad(),
        };
        r.render(
            &vs,
            &cam,
            &mut RenderScratch::default(),
            &mut want.view_mut(),
        )
        .unwrap();
        let mut o_d = vec![0f32; 1200];
        let mut o_rgb = vec![0u8; 3600];
        let mut o_s = vec![0u8; 1200];
        group
            .observe(
                &ctx,
                &mut scratch,
                [
                    SensorOut::F32(&mut o_d),
                    SensorOut::U8(&mut o_rgb),
                    SensorOut::U8(&mut o_s),
                ],
            )
            .unwrap();
        assert_eq!(o_rgb, want.rgb);
        assert_eq!(o_s, want.semantic);
        for (o, d) in o_d.iter().zip(&want.depth) {
            assert_eq!(*o, d.clamp(0.0, 4.0) / 4.0);
            assert!((0.0..=1.0).contains(o));
        }
        // A wrong buffer is an error, not a panic.
        let mut bad = vec![0u8; 1200];
        assert!(group
            .observe(
                &ctx,
                &mut scratch,
                [
                    SensorOut::U8(&mut bad),
                    SensorOut::U8(&mut o_rgb),
                    SensorOut::U8(&mut o_s),
                ],
            )
            .is_err());
    }
}

fn no_sources(scene_id: &str) -> Episode {
    Episode {
        episode_id: 0,
        scene_id: scene_id.into(),
        start: Pose {
            node: 0,
            heading: 0,
        },
        sources: vec![],
        target: 0,
        geodesic_distance: 0.0,
        optimal_actions: 0,
    }
}

#[test]
fn sensors_in_parallel_envs_match_on_any_thread_count() {
    use rayon::prelude::*;
    let mut entries = Vec::new();
    for seed in [5, 6] {
        let scene = generate(LayoutKind::Apartment, seed, "t").unwrap();
        let graph = NavGraph::build(&scene, &Default::default()).unwrap();
        entries.push(Arc::new(SceneEntry { scene, graph }));
    }
    let res = Resources {
        scenes: entries,
        bank: Arc::new(ClipBank::default()),
    };
    let mut env = vision_env(&["rgb", "depth", "semantic"]);
    env.vision.width = 24;
    env.vision.height = 20;
    let group = SensorGroup::new(&env, &res).unwrap();
    let episode = no_sources("");
    // 64 envs over both scenes, neighbours on one node with different headings (as an agent
    // turning in place: a stale frame would show). Each worker reuses one scratch for all the
    // envs it observes, so a frame kept for the wrong pose would be caught.
    let envs: Vec<(usize, Pose)> = (0..64u32)
        .map(|k| {
            let si = ((k / 8) % 2) as usize;
            let n = res.scenes[si].graph.num_nodes() as u32;
            (
                si,
                Pose {
                    node: ((k / 4) * 31) % n,
                    heading: (k % 4) as u8,
                },
            )
        })
        .collect();
    type Obs = (Vec<u8>, Vec<f32>, Vec<u8>);
    let run = |threads: usize| -> Vec<Obs> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            envs.par_iter()
                .map_init(
                    || group.new_scratch(),
                    |scratch, &(si, pose)| {
                        let ctx = SensorContext {
                            scene_index: si,
                            scene: &res.scenes[si],
                            episode: &episode,
                            pose,
                            step: 0,
                        };
                        let mut o: Obs =
                            (vec![0; 24 * 20 * 3], vec![0.0; 24 * 20], vec![0; 24 * 20]);
                        group
                            .observe(
                                &ctx,
                                scratch,
                                [
                                    SensorOut::U8(&mut o.0),
                                    SensorOut::F32(&mut o.1),
                                    SensorOut::U8(&mut o.2),
                                ],
                            )
                            .unwrap();
                        o
                    },
                )
                .collect()
        })
    };
    let a = run(1);
    let b = run(4);
    assert!(a == b, "observations differ between 1 and 4 threads");
    // And they equal a direct render of each env's pose in its own scene.
    let r = Renderer::new(&env.vision).unwrap();
    for (k, &(si, pose)) in envs.iter().enumerate() {
        let entry = &res.scenes[si];
        let vs = VisionScene::new(&entry.scene);
        let mut f = Frame::new(24, 20);
        let cam = Camera {
            position: entry.graph.position(pose.node),
            z: 1.5,
            heading: savn_sim::nav::heading_angle(pose.heading),
        };
        r.render(&vs, &cam, &mut RenderScratch::default(), &mut f.view_mut())
            .unwrap();
        assert_eq!(a[k].0, f.rgb, "env {k}");
        assert_eq!(a[k].2, f.semantic, "env {k}");
    }
}
