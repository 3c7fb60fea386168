//! Procedural scene generator: apartments, offices, hotel floors and single rooms.
//!
//! Plans are laid out on a 0.5 m cell grid (so walls fall on cell boundaries and the 0.5 m
//! navigation grid's nodes sit at cell centres, 0.25 m from any wall): rooms are rectangles of
//! cells, doors are 1 m gaps in the walls between two rooms, walls are the boundaries between
//! cells of different rooms merged into segments. Furniture boxes are then placed against walls
//! or in room centres, each kept only if every free cell stays reachable from every other.

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geom::{self, P2};
use super::{FurnitureBox, Opening, Room, RoomType, Scene, Wall};
use crate::error::Result;

/// Cell size of the layout grid in metres.
pub const CELL: f64 = 0.5;
/// Door width in cells (1 m) and height in metres.
const DOOR_CELLS: usize = 2;
const DOOR_HEIGHT: f64 = 2.1;
/// Clearance kept between furniture and the cell centres of a free cell (metres).
const CLEARANCE: f64 = 0.2;

/// The layout families of the generator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayoutKind {
    Apartment,
    Office,
    Hotel,
    Room,
}

impl LayoutKind {
    pub fn name(self) -> &'static str {
        match self {
            LayoutKind::Apartment => "apartment",
            LayoutKind::Office => "office",
            LayoutKind::Hotel => "hotel",
            LayoutKind::Room => "room",
        }
    }
    pub fn parse(s: &str) -> Option<LayoutKind> {
        [
            LayoutKind::Apartment,
            LayoutKind::Office,
            LayoutKind::Hotel,
            LayoutKind::Room,
        ]
        .into_iter()
        .find(|k| k.name() == s)
    }
}

/// A rectangle of cells: columns c0..c1, rows r0..r1 (exclusive ends).
#[derive(Clone, Copy, Debug, PartialEq)]
struct CellRect {
    c0: usize,
    r0: usize,
    c1: usize,
    r1: usize,
}

impl CellRect {
    fn w(&self) -> usize {
        self.c1 - self.c0
    }
    fn h(&self) -> usize {
        self.r1 - self.r0
    }
    fn area(&self) -> usize {
        self.w() * self.h()
    }
}

/// A unit edge of the cell grid: vertical at x = c spanning row r, or horizontal at y = r
/// spanning column c.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
enum Edge {
    V { c: usize, r: usize },
    H { r: usize, c: usize },
}

struct Plan {
    cols: usize,
    rows: usize,
    /// Room index per cell, -1 outside.
    label: Vec<i32>,
    rooms: Vec<(RoomType, CellRect)>,
    doors: Vec<Vec<Edge>>,
}

impl Plan {
    fn new(cols: usize, rows: usize) -> Plan {
        Plan {
            cols,
            rows,
            label: vec![-1; cols * rows],
            rooms: Vec::new(),
            doors: Vec::new(),
        }
    }
    fn add_room(&mut self, kind: RoomType, r: CellRect) -> usize {
        let id = self.rooms.len();
        for row in r.r0..r.r1 {
            for c in r.c0..r.c1 {
                self.label[row * self.cols + c] = id as i32;
            }
        }
        self.rooms.push((kind, r));
        id
    }
    fn at(&self, c: isize, r: isize) -> i32 {
        if c < 0 || r < 0 || c as usize >= self.cols || r as usize >= self.rows {
            -1
        } else {
            self.label[r as usize * self.cols + c as usize]
        }
    }
    /// Labels on the two sides of an edge.
    fn sides(&self, e: Edge) -> (i32, i32) {
        match e {
            Edge::V { c, r } => (
                self.at(c as isize - 1, r as isize),
                self.at(c as isize, r as isize),
            ),
            Edge::H { r, c } => (
                self.at(c as isize, r as isize - 1),
                self.at(c as isize, r as isize),
            ),
        }
    }
    /// Unit edges shared by rooms a and b, grouped in straight runs of consecutive edges.
    fn shared_runs(&self, a: i32, b: i32) -> Vec<Vec<Edge>> {
        let mut edges = Vec::new();
        for r in 0..self.rows {
            for c in 1..self.cols {
                let e = Edge::V { c, r };
                let (x, y) = self.sides(e);
                if (x, y) == (a, b) || (x, y) == (b, a) {
                    edges.push(e);
                }
            }
        }
        for r in 1..self.rows {
            for c in 0..self.cols {
                let e = Edge::H { r, c };
                let (x, y) = self.sides(e);
                if (x, y) == (a, b) || (x, y) == (b, a) {
                    edges.push(e);
                }
            }
        }
        edges.sort();
        let mut runs: Vec<Vec<Edge>> = Vec::new();
        for e in edges {
            let extends =
                runs.last()
                    .and_then(|run| run.last())
                    .is_some_and(|&last| match (last, e) {
                        (Edge::V { c: c0, r: r0 }, Edge::V { c, r }) => c0 == c && r == r0 + 1,
                        (Edge::H { r: r0, c: c0 }, Edge::H { r, c }) => r0 == r && c == c0 + 1,
                        _ => false,
                    });
            if let (true, Some(run)) = (extends, runs.last_mut()) {
                run.push(e);
            } else {
                runs.push(vec![e]);
            }
        }
        runs
    }
    /// Puts a 1 m door between rooms a and b (away from corners when the wall allows); false if
    /// they share no wall long enough.
    fn add_door(&mut self, a: usize, b: usize, rng: &mut ChaCha8Rng) -> bool {
        let runs: Vec<Vec<Edge>> = self
            .shared_runs(a as i32, b as i32)
            .into_iter()
            .filter(|r| r.len() >= DOOR_CELLS)
            .collect();
        if runs.is_empty() {
            return false;
        }
        let run = &runs[rng.random_range(0..runs.len())];
        let n = run.len();
        let start = if n >= DOOR_CELLS + 2 {
            rng.random_range(1..=n - DOOR_CELLS - 1)
        } else {
            rng.random_range(0..=n - DOOR_CELLS)
        };
        self.doors.push(run[start..start + DOOR_CELLS].to_vec());
        true
    }
    fn is_door(&self, e: Edge) -> bool {
        self.doors.iter().any(|d| d.contains(&e))
    }
    fn rooms_adjacent(&self, a: usize, b: usize) -> bool {
        self.shared_runs(a as i32, b as i32)
            .iter()
            .any(|r| r.len() >= DOOR_CELLS)
    }
}

fn pt(c: usize, r: usize) -> P2 {
    [c as f64 * CELL, r as f64 * CELL]
}

/// Generates a scene of `kind` from `seed`; the same inputs give the same scene.
pub fn generate(kind: LayoutKind, seed: u64, id: &str) -> Result<Scene> {
    let mut rng = crate::util::rng_from(&[seed, kind as u64]);
    let plan = match kind {
        LayoutKind::Apartment => apartment(&mut rng),
        LayoutKind::Office => office(&mut rng),
        LayoutKind::Hotel => hotel(&mut rng),
        LayoutKind::Room => single_room(&mut rng),
    };
    let ceiling_height = match kind {
        LayoutKind::Office => rng.random_range(2.7..3.1),
        _ => rng.random_range(2.5..2.9),
    };
    let ceiling_height = (ceiling_height * 20.0_f64).round() / 20.0;
    build_scene(&plan, kind, ceiling_height, id, &mut rng)
}

fn apartment(rng: &mut ChaCha8Rng) -> Plan {
    loop {
        let cols = rng.random_range(14..=26);
        let rows = rng.random_range(10..=20);
        let area_m2 = (cols * rows) as f64 * CELL * CELL;
        let target = ((area_m2 / 16.0).round() as usize).clamp(3, 7);
        let min_side = 5;
        let mut leaves = vec![CellRect {
            c0: 0,
            r0: 0,
            c1: cols,
            r1: rows,
        }];
        while leaves.len() < target {
            // Split the largest splittable leaf along its longer side.
            let mut order: Vec<usize> = (0..leaves.len()).collect();
            order.sort_by_key(|&i| std::cmp::Reverse(leaves[i].area()));
            let Some(&i) = order
                .iter()
                .find(|&&i| leaves[i].w().max(leaves[i].h()) >= 2 * min_side)
            else {
                break;
            };
            let l = leaves.swap_remove(i);
            let vertical = l.w() > l.h() || (l.w() == l.h() && rng.random_bool(0.5));
            if vertical {
                let cut = l.c0 + rng.random_range(min_side..=l.w() - min_side);
                leaves.push(CellRect { c1: cut, ..l });
                leaves.push(CellRect { c0: cut, ..l });
            } else {
                let cut = l.r0 + rng.random_range(min_side..=l.h() - min_side);
                leaves.push(CellRect { r1: cut, ..l });
                leaves.push(CellRect { r0: cut, ..l });
            }
        }
        leaves.sort_by_key(|l| (std::cmp::Reverse(l.area()), l.r0, l.c0));
        // Sometimes an L-shaped plan: drop a small corner leaf.
        if leaves.len() >= 5 && rng.random_bool(0.35) {
            let corner = |l: &CellRect| (l.c0 == 0 || l.c1 == cols) && (l.r0 == 0 || l.r1 == rows);
            if let Some(i) = (1..leaves.len()).rev().find(|&i| corner(&leaves[i])) {
                leaves.remove(i);
            }
        }
        let n = leaves.len();
        let mut plan = Plan::new(cols, rows);
        for (i, l) in leaves.iter().enumerate() {
            let thin = l.w().min(l.h()) <= 5 && l.w().max(l.h()) >= 3 * l.w().min(l.h());
            let kind = match i {
                0 => RoomType::LivingRoom,
                _ if i == n - 1 => RoomType::Bathroom,
                _ if thin => RoomType::Corridor,
                1 => RoomType::Kitchen,
                2 | 3 => RoomType::Bedroom,
                _ => RoomType::Office,
            };
            plan.add_room(kind, *l);
        }
        if connect_rooms(&mut plan, rng, 0.3) {
            return plan;
        }
    }
}

/// Doors along a random spanning tree of the room adjacency graph (rooms next to the living
/// room or a corridor first), plus an extra door with probability `extra`. False if the rooms
/// are not all connected.
fn connect_rooms(plan: &mut Plan, rng: &mut ChaCha8Rng, extra: f64) -> bool {
    let n = plan.rooms.len();
    let hub = |k: RoomType| {
        matches!(
            k,
            RoomType::LivingRoom | RoomType::Corridor | RoomType::Lobby
        )
    };
    let mut pairs = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            if plan.rooms_adjacent(a, b) {
                let bathroom =
                    plan.rooms[a].0 == RoomType::Bathroom || plan.rooms[b].0 == RoomType::Bathroom;
                let w = rng.random::<f64>()
                    - if hub(plan.rooms[a].0) || hub(plan.rooms[b].0) {
                        1.0
                    } else {
                        0.0
                    }
                    + if bathroom { 0.5 } else { 0.0 };
                pairs.push((w, a, b));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], i: usize) -> usize {
        let mut i = i;
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let mut unused = Vec::new();
    let mut joined = 1;
    for &(_, a, b) in &pairs {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb && plan.add_door(a, b, rng) {
            parent[ra] = rb;
            joined += 1;
        } else if ra != rb {
            continue;
        } else {
            unused.push((a, b));
        }
    }
    if joined < n {
        return false;
    }
    let bath = |p: &Plan, i: usize| p.rooms[i].0 == RoomType::Bathroom;
    if !unused.is_empty() && rng.random_bool(extra) {
        let (a, b) = unused[rng.random_range(0..unused.len())];
        if !bath(plan, a) && !bath(plan, b) {
            plan.add_door(a, b, rng);
        }
    }
    true
}

fn office(rng: &mut ChaCha8Rng) -> Plan {
    let cols = rng.random_range(20..=28);
    let side = rng.random_range(6..=8);
    let corridor_h = 3;
    let rows = 2 * side + corridor_h;
    let mut plan = Plan::new(cols, rows);
    let corridor = plan.add_room(
        RoomType::Corridor,
        CellRect {
            c0: 0,
            r0: side,
            c1: cols,
            r1: side + corridor_h,
        },
    );
    let mut meeting_done = false;
    for (r0, r1) in [(0, side), (side + corridor_h, rows)] {
        let mut c = 0;
        while c < cols {
            let rest = cols - c;
            let mut w = if rest <= 9 {
                rest
            } else {
                rng.random_range(5..=8).min(rest - 5)
            };
            let mut kind = RoomType::Office;
            if !meeting_done && rest >= 10 && rng.random_bool(0.4) {
                w = rng.random_range(8..=10).min(rest);
                if cols - (c + w) < 5 {
                    w = rest;
                }
                kind = RoomType::MeetingRoom;
                meeting_done = true;
            }
            let id = plan.add_room(
                kind,
                CellRect {
                    c0: c,
                    r0,
                    c1: c + w,
                    r1,
                },
            );
            plan.add_door(id, corridor, rng);
            c += w;
        }
    }
    plan
}

fn hotel(rng: &mut ChaCha8Rng) -> Plan {
    let n_rooms = rng.random_range(2..=3);
    let widths: Vec<usize> = (0..n_rooms).map(|_| rng.random_range(7..=9)).collect();
    let cols: usize = widths.iter().sum();
    let corridor_h = 3;
    let depth = rng.random_range(10..=12);
    let rows = corridor_h + depth;
    let mut plan = Plan::new(cols, rows);
    let corridor = plan.add_room(
        RoomType::Corridor,
        CellRect {
            c0: 0,
            r0: 0,
            c1: cols,
            r1: corridor_h,
        },
    );
    let mut c = 0;
    for (i, &w) in widths.iter().enumerate() {
        let bw = 4;
        let bh = rng.random_range(4..=5);
        // Bathroom in the corridor-side corner, alternating sides.
        let (bc0, rc0) = if i % 2 == 0 {
            (c, c + bw)
        } else {
            (c + w - bw, c)
        };
        let room = plan.add_room(
            RoomType::HotelRoom,
            CellRect {
                c0: rc0,
                r0: corridor_h,
                c1: rc0 + w - bw,
                r1: corridor_h + bh,
            },
        );
        // The rest of the room above the bathroom row belongs to the same room: an L shape
        // is two rectangles with one name, so add the upper part as a second rect.
        let upper = plan.add_room(
            RoomType::HotelRoom,
            CellRect {
                c0: c,
                r0: corridor_h + bh,
                c1: c + w,
                r1: rows,
            },
        );
        let bath = plan.add_room(
            RoomType::Bathroom,
            CellRect {
                c0: bc0,
                r0: corridor_h,
                c1: bc0 + bw,
                r1: corridor_h + bh,
            },
        );
        merge_rooms(&mut plan, room, upper);
        plan.add_door(room, corridor, rng);
        plan.add_door(bath, room, rng);
        c += w;
    }
    plan
}

/// Makes `b` part of room `a` (one space made of two rectangles): cells keep a's label, so no
/// wall separates them.
fn merge_rooms(plan: &mut Plan, a: usize, b: usize) {
    for l in plan.label.iter_mut() {
        if *l == b as i32 {
            *l = a as i32;
        }
    }
}

fn single_room(rng: &mut ChaCha8Rng) -> Plan {
    let cols = rng.random_range(10..=18);
    let rows = rng.random_range(8..=14);
    let mut plan = Plan::new(cols, rows);
    let kind = if rng.random_bool(0.5) {
        RoomType::LivingRoom
    } else {
        RoomType::Office
    };
    plan.add_room(
        kind,
        CellRect {
            c0: 0,
            r0: 0,
            c1: cols,
            r1: rows,
        },
    );
    plan
}

/// A furniture item: footprint along the wall x depth, height, material, placement.
struct Item {
    label: &'static str,
    w: f64,
    d: f64,
    h: f64,
    material: &'static str,
    centre: bool,
    p: f64,
}

const fn item(
    label: &'static str,
    w: f64,
    d: f64,
    h: f64,
    material: &'static str,
    centre: bool,
    p: f64,
) -> Item {
    Item {
        label,
        w,
        d,
        h,
        material,
        centre,
        p,
    }
}

fn furniture(kind: RoomType) -> &'static [Item] {
    match kind {
        RoomType::LivingRoom | RoomType::Lobby | RoomType::Room => {
            const T: &[Item] = &[
                item("sofa", 2.0, 0.9, 0.85, "upholstery", false, 0.95),
                item("tv_stand", 1.6, 0.45, 0.55, "wood", false, 0.8),
                item("bookshelf", 1.0, 0.35, 2.0, "wood", false, 0.7),
                item("coffee_table", 1.1, 0.6, 0.45, "wood", true, 0.8),
                item("armchair", 0.85, 0.85, 0.9, "upholstery", false, 0.5),
            ];
            T
        }
        RoomType::Kitchen => {
            const T: &[Item] = &[
                item("counter", 2.4, 0.6, 0.9, "ceramic", false, 1.0),
                item("fridge", 0.7, 0.7, 1.85, "metal", false, 0.9),
                item("dining_table", 1.2, 0.8, 0.75, "wood", true, 0.8),
            ];
            T
        }
        RoomType::Bedroom => {
            const T: &[Item] = &[
                item("bed", 1.6, 2.0, 0.55, "upholstery", false, 1.0),
                item("wardrobe", 1.2, 0.6, 2.1, "wood", false, 0.9),
                item("nightstand", 0.45, 0.4, 0.55, "wood", false, 0.6),
                item("desk", 1.2, 0.6, 0.75, "wood", false, 0.4),
            ];
            T
        }
        RoomType::Bathroom => {
            const T: &[Item] = &[
                item("bathtub", 1.7, 0.75, 0.6, "ceramic", false, 0.7),
                item("sink", 0.6, 0.45, 0.85, "ceramic", false, 1.0),
                item("toilet", 0.4, 0.65, 0.45, "ceramic", false, 1.0),
            ];
            T
        }
        RoomType::Office => {
            const T: &[Item] = &[
                item("desk", 1.4, 0.7, 0.75, "wood", false, 1.0),
                item("desk", 1.4, 0.7, 0.75, "wood", false, 0.6),
                item("cabinet", 0.8, 0.45, 1.3, "metal", false, 0.7),
                item("bookshelf", 1.0, 0.35, 2.0, "wood", false, 0.5),
            ];
            T
        }
        RoomType::MeetingRoom => {
            const T: &[Item] = &[
                item("meeting_table", 2.4, 1.1, 0.75, "wood", true, 1.0),
                item("cabinet", 1.2, 0.45, 0.9, "wood", false, 0.6),
            ];
            T
        }
        RoomType::HotelRoom => {
            const T: &[Item] = &[
                item("bed", 1.8, 2.0, 0.6, "upholstery", false, 1.0),
                item("desk", 1.2, 0.55, 0.75, "wood", false, 0.8),
                item("wardrobe", 1.0, 0.6, 2.1, "wood", false, 0.8),
                item("armchair", 0.8, 0.8, 0.9, "upholstery", false, 0.5),
            ];
            T
        }
        RoomType::Corridor => {
            const T: &[Item] = &[item("cabinet", 0.8, 0.35, 0.9, "wood", false, 0.4)];
            T
        }
    }
}

fn floor_material(kind: RoomType, rng: &mut ChaCha8Rng) -> &'static str {
    match kind {
        RoomType::Kitchen | RoomType::Bathroom => "tile",
        RoomType::Office | RoomType::MeetingRoom => "carpet",
        RoomType::HotelRoom | RoomType::Bedroom => "carpet_felt",
        RoomType::Corridor | RoomType::Lobby => "wood_floor_rug",
        _ => {
            if rng.random_bool(0.5) {
                "carpet_felt"
            } else {
                "wood_floor_rug"
            }
        }
    }
}

/// Rooms of a dwelling with windows get curtains on their outer walls (a thin box against the
/// wall, clear of the 0.25 m row of navigation nodes): living rooms, bedrooms, kitchens, hotel
/// rooms, single rooms. Offices keep bare windows (their acoustic ceiling does the work).
fn has_curtains(kind: RoomType) -> bool {
    matches!(
        kind,
        RoomType::LivingRoom
            | RoomType::Bedroom
            | RoomType::Kitchen
            | RoomType::HotelRoom
            | RoomType::Room
    )
}

/// Depth of a curtain box (metres); with `HANG_GAP` it ends 0.04 m from its wall, so nodes
/// 0.25 m from the wall keep more than the 0.2 m furniture clearance.
const CURTAIN_DEPTH: f64 = 0.02;

/// Gap between a wall and what hangs in front of it (curtains, towels): a curtain hangs clear of
/// its wall, and a box face flush with a wall would be coplanar with it (ties in the renderer).
const HANG_GAP: f64 = 0.02;

fn build_scene(
    plan: &Plan,
    kind: LayoutKind,
    ceiling_height: f64,
    id: &str,
    rng: &mut ChaCha8Rng,
) -> Result<Scene> {
    let outer = if kind == LayoutKind::Office {
        "concrete"
    } else {
        "plaster"
    };
    let wall_material = |a: i32, b: i32| -> &'static str {
        let kind_of = |l: i32| (l >= 0).then(|| plan.rooms[l as usize].0);
        let (ka, kb) = (kind_of(a), kind_of(b));
        if ka == Some(RoomType::Bathroom) || kb == Some(RoomType::Bathroom) {
            "tile"
        } else if a < 0 || b < 0 {
            outer
        } else if ka == Some(RoomType::MeetingRoom) || kb == Some(RoomType::MeetingRoom) {
            "glass"
        } else {
            "drywall"
        }
    };
    // Wall unit edges grouped into maximal straight segments of one material.
    let mut walls: Vec<Wall> = Vec::new();
    let push_run = |walls: &mut Vec<Wall>, a: P2, b: P2, m: &str| {
        walls.push(Wall {
            a,
            b,
            height: ceiling_height,
            material: m.to_string(),
        });
    };
    for c in 0..=plan.cols {
        let mut run: Option<(usize, &str)> = None;
        for r in 0..=plan.rows {
            let unit = (r < plan.rows)
                .then(|| {
                    let e = Edge::V { c, r };
                    let (a, b) = plan.sides(e);
                    (a != b && !plan.is_door(e)).then(|| wall_material(a, b))
                })
                .flatten();
            match (run, unit) {
                (Some((_, m0)), Some(m)) if m == m0 => {}
                (prev, next) => {
                    if let Some((r0, m0)) = prev {
                        push_run(&mut walls, pt(c, r0), pt(c, r), m0);
                    }
                    run = next.map(|m| (r, m));
                }
            }
        }
    }
    for r in 0..=plan.rows {
        let mut run: Option<(usize, &str)> = None;
        for c in 0..=plan.cols {
            let unit = (c < plan.cols)
                .then(|| {
                    let e = Edge::H { r, c };
                    let (a, b) = plan.sides(e);
                    (a != b && !plan.is_door(e)).then(|| wall_material(a, b))
                })
                .flatten();
            match (run, unit) {
                (Some((_, m0)), Some(m)) if m == m0 => {}
                (prev, next) => {
                    if let Some((c0, m0)) = prev {
                        push_run(&mut walls, pt(c0, r), pt(c, r), m0);
                    }
                    run = next.map(|m| (c, m));
                }
            }
        }
    }
    let openings: Vec<Opening> = plan
        .doors
        .iter()
        .map(|d| {
            let (a, b) = match (d[0], d[d.len() - 1]) {
                (Edge::V { c, r: r0 }, Edge::V { r: r1, .. }) => (pt(c, r0), pt(c, r1 + 1)),
                (Edge::H { r, c: c0 }, Edge::H { c: c1, .. }) => (pt(c0, r), pt(c1 + 1, r)),
                _ => (pt(0, 0), pt(0, 0)),
            };
            let (la, lb) = plan.sides(d[0]);
            Opening {
                a,
                b,
                height: DOOR_HEIGHT.min(ceiling_height),
                material: wall_material(la, lb).to_string(),
            }
        })
        .collect();
    // Rooms in metres; merged rectangles keep the name of the room they joined.
    let mut rooms = Vec::new();
    let mut counts = std::collections::HashMap::new();
    let mut names = vec![String::new(); plan.rooms.len()];
    let mut floors = vec![""; plan.rooms.len()];
    for (i, (k, _)) in plan.rooms.iter().enumerate() {
        let n = counts.entry(*k).or_insert(0);
        *n += 1;
        names[i] = format!(
            "{}_{}",
            serde_json::to_value(k)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            n
        );
        floors[i] = floor_material(*k, rng);
    }
    for (k, r) in &plan.rooms {
        // A merged rectangle: its cells carry another room's label.
        let owner = plan.label[r.r0 * plan.cols + r.c0] as usize;
        rooms.push(Room {
            name: names[owner].clone(),
            kind: *k,
            min: pt(r.c0, r.r0),
            max: pt(r.c1, r.r1),
            floor_material: floors[owner].to_string(),
        });
    }
    let boxes = place_furniture(plan, &openings, ceiling_height, rng);
    let ceiling = if kind == LayoutKind::Office {
        "acoustic_tile"
    } else {
        "ceiling_plaster"
    };
    Scene::new(
        id,
        kind.name(),
        ceiling_height,
        ceiling,
        walls,
        openings,
        boxes,
        rooms,
        vec![],
    )
}

fn place_furniture(
    plan: &Plan,
    openings: &[Opening],
    ceiling_height: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<FurnitureBox> {
    let mut boxes: Vec<FurnitureBox> = Vec::new();
    for (kind, r) in &plan.rooms {
        let owner = plan.label[r.r0 * plan.cols + r.c0];
        let (lo, hi) = (pt(r.c0, r.r0), pt(r.c1, r.r1));
        let cells = r.area();
        if has_curtains(*kind) {
            boxes.extend(curtains(plan, r, ceiling_height, openings));
        }
        if *kind == RoomType::Bathroom {
            boxes.extend(towel(r, openings));
        }
        for it in furniture(*kind) {
            if !rng.random_bool(it.p) {
                continue;
            }
            for _attempt in 0..12 {
                let cand = propose(it, lo, hi, rng);
                let Some(b) = cand else { break };
                let gap = 0.05;
                let overlaps = boxes.iter().any(|o| {
                    b.min[0] < o.max[0] + gap
                        && b.max[0] > o.min[0] - gap
                        && b.min[1] < o.max[1] + gap
                        && b.max[1] > o.min[1] - gap
                });
                let blocks_door = openings.iter().any(|o| {
                    let mid = geom::scale(geom::add(o.a, o.b), 0.5);
                    let q = [
                        mid[0].clamp(b.min[0], b.max[0]),
                        mid[1].clamp(b.min[1], b.max[1]),
                    ];
                    geom::dist(mid, q) < 1.0
                });
                if overlaps || blocks_door {
                    continue;
                }
                boxes.push(b);
                let free_in_room = (r.r0..r.r1)
                    .flat_map(|row| (r.c0..r.c1).map(move |c| (c, row)))
                    .filter(|&(c, row)| {
                        plan.label[row * plan.cols + c] == owner && cell_free(c, row, &boxes)
                    })
                    .count();
                if free_in_room * 2 < cells || !all_free_connected(plan, &boxes) {
                    boxes.pop();
                    continue;
                }
                break;
            }
        }
    }
    boxes
}

/// Curtains on the outer sides of room `r` (sides whose every cell borders the outside): one
/// per side, centred, up to 2.4 m wide, from 0.1 m above the floor to 0.1 m below the ceiling.
fn curtains(
    plan: &Plan,
    r: &CellRect,
    ceiling_height: f64,
    openings: &[Opening],
) -> Vec<FurnitureBox> {
    let (lo, hi) = (pt(r.c0, r.r0), pt(r.c1, r.r1));
    let outside_row = |row: isize| (r.c0..r.c1).all(|c| plan.at(c as isize, row) < 0);
    let outside_col = |col: isize| (r.r0..r.r1).all(|row| plan.at(col, row as isize) < 0);
    let mut out = Vec::new();
    let h = ceiling_height - 0.1;
    let round = |v: f64| (v * 100.0).round() / 100.0;
    let span = |a: f64, b: f64| {
        let w = (b - a - 0.4).min(2.4);
        let m = 0.5 * (a + b);
        (w >= 0.8).then(|| (round(m - w / 2.0), round(m + w / 2.0)))
    };
    let (g, d) = (HANG_GAP, HANG_GAP + CURTAIN_DEPTH);
    if outside_row(r.r0 as isize - 1) {
        if let Some((x0, x1)) = span(lo[0], hi[0]) {
            out.push(([x0, lo[1] + g], [x1, lo[1] + d]));
        }
    }
    if outside_row(r.r1 as isize) {
        if let Some((x0, x1)) = span(lo[0], hi[0]) {
            out.push(([x0, hi[1] - d], [x1, hi[1] - g]));
        }
    }
    if outside_col(r.c0 as isize - 1) {
        if let Some((y0, y1)) = span(lo[1], hi[1]) {
            out.push(([lo[0] + g, y0], [lo[0] + d, y1]));
        }
    }
    if outside_col(r.c1 as isize) {
        if let Some((y0, y1)) = span(lo[1], hi[1]) {
            out.push(([hi[0] - d, y0], [hi[0] - g, y1]));
        }
    }
    out.into_iter()
        .filter(|(min, max)| {
            // Not across a door (outer walls have none today; kept for safety).
            !openings
                .iter()
                .any(|o| geom::segment_rect_dist(o.a, o.b, *min, *max) < 0.05)
        })
        .map(|(min, max)| FurnitureBox {
            label: "curtain".into(),
            min,
            max,
            height: h,
            material: "curtain".into(),
        })
        .collect()
}

/// Towels on a rail (cotton, as the curtains): 0.8 m wide, 2 cm deep (2 cm off the wall), 1.6 m high, in the middle
/// of the first side of the bathroom `r` (south, north, west, east) not taken by a door.
fn towel(r: &CellRect, openings: &[Opening]) -> Option<FurnitureBox> {
    let (lo, hi) = (pt(r.c0, r.r0), pt(r.c1, r.r1));
    let (mx, my) = (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
    let (w, g, d) = (0.4, HANG_GAP, HANG_GAP + CURTAIN_DEPTH);
    [
        ([mx - w, lo[1] + g], [mx + w, lo[1] + d]),
        ([mx - w, hi[1] - d], [mx + w, hi[1] - g]),
        ([lo[0] + g, my - w], [lo[0] + d, my + w]),
        ([hi[0] - d, my - w], [hi[0] - g, my + w]),
    ]
    .into_iter()
    .find(|(min, max)| {
        !openings
            .iter()
            .any(|o| geom::segment_rect_dist(o.a, o.b, *min, *max) < 0.05)
    })
    .map(|(min, max)| FurnitureBox {
        label: "towel".into(),
        min,
        max,
        height: 1.6,
        material: "curtain".into(),
    })
}

/// A candidate footprint for `it` in the room [lo, hi]: against a random wall, or near the centre.
fn propose(it: &Item, lo: P2, hi: P2, rng: &mut ChaCha8Rng) -> Option<FurnitureBox> {
    let (rw, rd) = (hi[0] - lo[0], hi[1] - lo[1]);
    let gap = 0.03;
    let round = |v: f64| (v * 100.0).round() / 100.0;
    let (min, max) = if it.centre {
        let (w, d) = if rw >= rd { (it.w, it.d) } else { (it.d, it.w) };
        if w + 1.2 > rw || d + 1.2 > rd {
            return None;
        }
        let cx = lo[0] + rw / 2.0 + rng.random_range(-0.3..=0.3);
        let cy = lo[1] + rd / 2.0 + rng.random_range(-0.3..=0.3);
        ([cx - w / 2.0, cy - d / 2.0], [cx + w / 2.0, cy + d / 2.0])
    } else {
        let side = rng.random_range(0..4);
        let along = if side % 2 == 0 { rw } else { rd };
        let w = it.w.min(along - 0.4);
        if w < it.w * 0.6 || it.d + 0.8 > if side % 2 == 0 { rd } else { rw } {
            return None;
        }
        let t = rng.random_range(0.0..=(along - w - 2.0 * gap).max(0.0)) + gap;
        match side {
            0 => (
                [lo[0] + t, lo[1] + gap],
                [lo[0] + t + w, lo[1] + gap + it.d],
            ),
            1 => (
                [hi[0] - gap - it.d, lo[1] + t],
                [hi[0] - gap, lo[1] + t + w],
            ),
            2 => (
                [lo[0] + t, hi[1] - gap - it.d],
                [lo[0] + t + w, hi[1] - gap],
            ),
            _ => (
                [lo[0] + gap, lo[1] + t],
                [lo[0] + gap + it.d, lo[1] + t + w],
            ),
        }
    };
    Some(FurnitureBox {
        label: it.label.to_string(),
        min: [round(min[0]), round(min[1])],
        max: [round(max[0]), round(max[1])],
        height: it.h,
        material: it.material.to_string(),
    })
}

fn cell_free(c: usize, r: usize, boxes: &[FurnitureBox]) -> bool {
    let p = [(c as f64 + 0.5) * CELL, (r as f64 + 0.5) * CELL];
    boxes.iter().all(|b| {
        let q = [
            p[0].clamp(b.min[0], b.max[0]),
            p[1].clamp(b.min[1], b.max[1]),
        ];
        geom::dist(p, q) > CLEARANCE
    })
}

/// Every free cell reachable from every other (moves within a room or through a door).
fn all_free_connected(plan: &Plan, boxes: &[FurnitureBox]) -> bool {
    let (cols, rows) = (plan.cols, plan.rows);
    let free: Vec<bool> = (0..cols * rows)
        .map(|i| plan.label[i] >= 0 && cell_free(i % cols, i / cols, boxes))
        .collect();
    let total = free.iter().filter(|&&f| f).count();
    let Some(s) = free.iter().position(|&f| f) else {
        return false;
    };
    let mut seen = vec![false; cols * rows];
    seen[s] = true;
    let mut q = VecDeque::from([s]);
    let mut count = 0;
    while let Some(i) = q.pop_front() {
        count += 1;
        let (c, r) = (i % cols, i / cols);
        let mut visit = |j: usize, e: Edge| {
            if free[j] && !seen[j] && (plan.label[j] == plan.label[i] || plan.is_door(e)) {
                seen[j] = true;
                q.push_back(j);
            }
        };
        if c + 1 < cols {
            visit(i + 1, Edge::V { c: c + 1, r });
        }
        if c > 0 {
            visit(i - 1, Edge::V { c, r });
        }
        if r + 1 < rows {
            visit(i + cols, Edge::H { r: r + 1, c });
        }
        if r > 0 {
            visit(i - cols, Edge::H { r, c });
        }
    }
    count == total
}
