//! Scenes: 2.5-D floor plans (walls with height and material, openings, furniture boxes,
//! rooms with types, a ceiling height), their JSON format, validation and generators.
//!
//! The JSON format (`docs/scene-format.md`) is exactly the serde form of [`Scene`]: unknown
//! fields are rejected, every field is required except `materials` (custom materials that
//! extend or override the built-in table). Coordinates are metres in the world frame (x east,
//! y north, floor at z = 0).

pub mod generate;
pub mod geom;
mod materials;
pub mod sets;

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use materials::{builtin_materials, Material, BANDS_HZ, NUM_BANDS};

use crate::error::{Result, SimError};
use geom::P2;

/// A wall segment from `a` to `b` (zero thickness), rising from the floor to `height`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    pub a: P2,
    pub b: P2,
    pub height: f64,
    pub material: String,
}

/// A gap in the walls (a door) from `a` to `b`; the wall continues above `height` (the lintel).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Opening {
    pub a: P2,
    pub b: P2,
    pub height: f64,
    /// Material of the lintel above the opening.
    pub material: String,
}

/// An axis-aligned furniture box standing on the floor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FurnitureBox {
    pub label: String,
    pub min: P2,
    pub max: P2,
    pub height: f64,
    pub material: String,
}

/// The kind of a room (drives furniture and floor materials, and the renderer's colours).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomType {
    LivingRoom,
    Kitchen,
    Bedroom,
    Bathroom,
    Corridor,
    Office,
    MeetingRoom,
    HotelRoom,
    Lobby,
    Room,
}

impl RoomType {
    pub const ALL: [RoomType; 10] = [
        RoomType::LivingRoom,
        RoomType::Kitchen,
        RoomType::Bedroom,
        RoomType::Bathroom,
        RoomType::Corridor,
        RoomType::Office,
        RoomType::MeetingRoom,
        RoomType::HotelRoom,
        RoomType::Lobby,
        RoomType::Room,
    ];
}

/// A rectangular room (an L-shaped space is two rooms with the same name).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    pub name: String,
    pub kind: RoomType,
    pub min: P2,
    pub max: P2,
    pub floor_material: String,
}

/// A 2.5-D scene. Build it with [`Scene::from_json`], a generator, or [`Scene::shoebox`];
/// every constructor validates and resolves materials, so a `Scene` in hand is always valid.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Format version; currently 1.
    pub version: u32,
    pub id: String,
    /// "apartment", "office", "hotel", "shoebox" or any user string.
    pub kind: String,
    pub ceiling_height: f64,
    pub ceiling_material: String,
    pub walls: Vec<Wall>,
    pub openings: Vec<Opening>,
    pub boxes: Vec<FurnitureBox>,
    pub rooms: Vec<Room>,
    /// Custom materials; they extend (and by name override) the built-in table.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub materials: Vec<Material>,
    #[serde(skip)]
    resolved: Resolved,
}

/// Material indices resolved at validation time (into [`Scene::material_table`]).
#[derive(Clone, Debug, Default)]
struct Resolved {
    table: Vec<Material>,
    wall: Vec<usize>,
    opening: Vec<usize>,
    boxes: Vec<usize>,
    room_floor: Vec<usize>,
    ceiling: usize,
    bounds: (P2, P2),
}

impl PartialEq for Scene {
    fn eq(&self, other: &Self) -> bool {
        self.version == other.version
            && self.id == other.id
            && self.kind == other.kind
            && self.ceiling_height == other.ceiling_height
            && self.ceiling_material == other.ceiling_material
            && self.walls == other.walls
            && self.openings == other.openings
            && self.boxes == other.boxes
            && self.rooms == other.rooms
            && self.materials == other.materials
    }
}

/// Smallest wall segment length accepted (metres).
pub const MIN_WALL_LENGTH: f64 = 1e-3;

/// Limits of a scene (documented in docs/limits.md): every size a file can set is bounded, so
/// nothing downstream allocates or loops in proportion to an unchecked number.
/// Largest side of the rooms' bounding box (metres).
pub const MAX_EXTENT: f64 = 200.0;
/// Most walls (as given, and after splitting at openings).
pub const MAX_WALLS: usize = 4096;
/// Most openings.
pub const MAX_OPENINGS: usize = 1024;
/// Most furniture boxes.
pub const MAX_BOXES: usize = 4096;
/// Most rooms.
pub const MAX_ROOMS: usize = 1024;
/// Most custom materials.
pub const MAX_MATERIALS: usize = 256;
/// Largest scene file (bytes).
pub const MAX_FILE_BYTES: u64 = 64 << 20;

impl Scene {
    /// Builds and validates a scene from its parts.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        id: impl Into<String>,
        kind: impl Into<String>,
        ceiling_height: f64,
        ceiling_material: impl Into<String>,
        walls: Vec<Wall>,
        openings: Vec<Opening>,
        boxes: Vec<FurnitureBox>,
        rooms: Vec<Room>,
        materials: Vec<Material>,
    ) -> Result<Scene> {
        let mut s = Scene {
            version: 1,
            id: id.into(),
            kind: kind.into(),
            ceiling_height,
            ceiling_material: ceiling_material.into(),
            walls,
            openings,
            boxes,
            rooms,
            materials,
            resolved: Resolved::default(),
        };
        s.validate()?;
        Ok(s)
    }

    /// A single rectangular room `width` (x) by `depth` (y) by `height`, with one custom
    /// material of uniform energy `absorption` and `scattering` in every band on all six
    /// surfaces. The room spans [0, width] x [0, depth].
    pub fn shoebox(
        width: f64,
        depth: f64,
        height: f64,
        absorption: f64,
        scattering: f64,
    ) -> Result<Scene> {
        for (name, v) in [("width", width), ("depth", depth), ("height", height)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::argument(
                    name,
                    format!("expected a positive size in metres, got {v}"),
                ));
            }
        }
        for (name, v) in [("absorption", absorption), ("scattering", scattering)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(SimError::argument(
                    name,
                    format!("expected a coefficient in [0, 1], got {v}"),
                ));
            }
        }
        let mat = "shoebox";
        let c = [[0.0, 0.0], [width, 0.0], [width, depth], [0.0, depth]];
        let walls = (0..4)
            .map(|i| Wall {
                a: c[i],
                b: c[(i + 1) % 4],
                height,
                material: mat.into(),
            })
            .collect();
        let rooms = vec![Room {
            name: "room".into(),
            kind: RoomType::Room,
            min: [0.0, 0.0],
            max: [width, depth],
            floor_material: mat.into(),
        }];
        Scene::new(
            format!("shoebox-{width}x{depth}x{height}"),
            "shoebox",
            height,
            mat,
            walls,
            vec![],
            vec![],
            rooms,
            vec![Material::uniform(
                mat,
                absorption,
                scattering,
                [205, 200, 190],
            )],
        )
    }

    /// Parses and validates a scene from JSON text; `origin` names the file in errors.
    pub fn from_json(text: &str, origin: &str) -> Result<Scene> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let mut s: Scene = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let field = match json_error_field(&inner) {
                Some(name) if path == "." => name,
                Some(name) => format!("{path}.{name}"),
                None if path == "." => format!("line {} column {}", inner.line(), inner.column()),
                None => path,
            };
            SimError::scene(origin, field, inner.to_string())
        })?;
        if s.id.is_empty() {
            s.id = origin.to_string();
        }
        s.validate().map_err(|e| match e {
            SimError::Scene { field, reason, .. } => SimError::scene(origin, field, reason),
            other => other,
        })?;
        Ok(s)
    }

    /// Loads a scene JSON file. A file that is not UTF-8 text, or larger than
    /// [`MAX_FILE_BYTES`], is a `SimError::Scene` naming it (not an I/O error).
    pub fn load(path: &Path) -> Result<Scene> {
        use std::io::Read;
        let origin = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|e| SimError::io(path, e))?;
        let mut bytes = Vec::new();
        f.take(MAX_FILE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| SimError::io(path, e))?;
        if bytes.len() as u64 > MAX_FILE_BYTES {
            return Err(SimError::scene(
                origin,
                "file",
                format!("larger than {MAX_FILE_BYTES} bytes; expected a scene JSON file"),
            ));
        }
        let text = String::from_utf8(bytes).map_err(|e| {
            SimError::scene(
                &origin,
                "file",
                format!(
                    "not UTF-8 text (invalid byte at offset {}); expected a scene JSON file",
                    e.utf8_error().valid_up_to()
                ),
            )
        })?;
        Scene::from_json(&text, &origin)
    }

    /// Serialises to pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Writes the scene JSON atomically (temporary file, then rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::util::write_atomic(path, self.to_json().as_bytes())
    }

    /// Validates geometry and materials and resolves material names.
    pub fn validate(&mut self) -> Result<()> {
        let id = self.id.clone();
        let err = |field: String, reason: String| SimError::scene(&id, field, reason);
        if self.version != 1 {
            return Err(err(
                "version".into(),
                format!("expected 1, got {}", self.version),
            ));
        }
        if !(self.ceiling_height.is_finite()
            && self.ceiling_height > 0.5
            && self.ceiling_height <= 50.0)
        {
            return Err(err(
                "ceiling_height".into(),
                format!(
                    "expected a height in (0.5, 50] m, got {}",
                    self.ceiling_height
                ),
            ));
        }
        for (field, n, max) in [
            ("walls", self.walls.len(), MAX_WALLS),
            ("openings", self.openings.len(), MAX_OPENINGS),
            ("boxes", self.boxes.len(), MAX_BOXES),
            ("rooms", self.rooms.len(), MAX_ROOMS),
            ("materials", self.materials.len(), MAX_MATERIALS),
        ] {
            if n > max {
                return Err(err(
                    field.into(),
                    format!("expected at most {max} entries, got {n}"),
                ));
            }
        }
        // Material table: built-ins, then custom ones (override a built-in by name; two
        // custom materials of one name are an error, not "last wins").
        let mut table = builtin_materials();
        for (i, m) in self.materials.iter().enumerate() {
            m.check(&format!("materials[{i}]"))
                .map_err(|(f, r)| err(f, r))?;
            if let Some(j) = self.materials[..i].iter().position(|o| o.name == m.name) {
                return Err(err(
                    format!("materials[{i}].name"),
                    format!(
                        "`{}` is already the name of materials[{j}]; expected unique names",
                        m.name
                    ),
                ));
            }
            match table.iter().position(|t| t.name == m.name) {
                Some(j) => table[j] = m.clone(),
                None => table.push(m.clone()),
            }
        }
        let index: HashMap<&str, usize> = table
            .iter()
            .enumerate()
            .map(|(i, m)| (m.name.as_str(), i))
            .collect();
        let known = || {
            let mut names: Vec<&str> = index.keys().copied().collect();
            names.sort_unstable();
            names.join(", ")
        };
        let lookup = |field: String, name: &str| -> Result<usize> {
            index.get(name).copied().ok_or_else(|| {
                err(
                    field,
                    format!("unknown material `{name}`; expected one of: {}", known()),
                )
            })
        };
        if self.rooms.is_empty() {
            return Err(err("rooms".into(), "expected at least one room".into()));
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        let mut room_floor = Vec::with_capacity(self.rooms.len());
        for (i, r) in self.rooms.iter().enumerate() {
            check_rect(&r.min, &r.max).map_err(|m| err(format!("rooms[{i}]"), m))?;
            room_floor.push(lookup(
                format!("rooms[{i}].floor_material"),
                &r.floor_material,
            )?);
            for k in 0..2 {
                lo[k] = lo[k].min(r.min[k]);
                hi[k] = hi[k].max(r.max[k]);
            }
        }
        for k in 0..2 {
            if hi[k] - lo[k] > MAX_EXTENT {
                return Err(err(
                    "rooms".into(),
                    format!(
                        "the rooms span {:.1} m in {}; expected at most {MAX_EXTENT} m",
                        hi[k] - lo[k],
                        ["x", "y"][k]
                    ),
                ));
            }
        }
        for (j, b) in self.rooms.iter().enumerate() {
            for (i, a) in self.rooms[..j].iter().enumerate() {
                let w = a.max[0].min(b.max[0]) - a.min[0].max(b.min[0]);
                let h = a.max[1].min(b.max[1]) - a.min[1].max(b.min[1]);
                if w > 1e-6 && h > 1e-6 {
                    return Err(err(
                        format!("rooms[{j}]"),
                        format!(
                            "overlaps rooms[{i}] (`{}`) by {:.3} m x {:.3} m; expected rooms \
                             that share at most an edge",
                            a.name, w, h
                        ),
                    ));
                }
            }
        }
        let tol = 1e-6;
        let inside = |p: &P2| {
            p[0] >= lo[0] - tol && p[0] <= hi[0] + tol && p[1] >= lo[1] - tol && p[1] <= hi[1] + tol
        };
        split_walls_at_openings(&mut self.walls, &self.openings);
        if self.walls.len() > MAX_WALLS {
            return Err(err(
                "walls".into(),
                format!(
                    "expected at most {MAX_WALLS} wall pieces after splitting at the openings, got {}",
                    self.walls.len()
                ),
            ));
        }
        let mut wall = Vec::with_capacity(self.walls.len());
        for (i, w) in self.walls.iter().enumerate() {
            check_segment(&w.a, &w.b).map_err(|m| err(format!("walls[{i}]"), m))?;
            if !(w.height > 0.0 && w.height <= self.ceiling_height + tol) {
                return Err(err(
                    format!("walls[{i}].height"),
                    format!(
                        "expected a height in (0, ceiling_height = {}], got {}",
                        self.ceiling_height, w.height
                    ),
                ));
            }
            if !inside(&w.a) || !inside(&w.b) {
                return Err(err(
                    format!("walls[{i}]"),
                    "expected the wall inside the rooms' bounding box".into(),
                ));
            }
            wall.push(lookup(format!("walls[{i}].material"), &w.material)?);
        }
        let mut opening = Vec::with_capacity(self.openings.len());
        for (i, o) in self.openings.iter().enumerate() {
            check_segment(&o.a, &o.b).map_err(|m| err(format!("openings[{i}]"), m))?;
            if !(o.height > 0.0 && o.height <= self.ceiling_height + tol) {
                return Err(err(
                    format!("openings[{i}].height"),
                    format!("expected a height in (0, ceiling_height], got {}", o.height),
                ));
            }
            // In a wall (collinear with a piece of it), or spanning a whole wall that the split
            // removed (both ends on walls, e.g. an archway between two corners).
            let touches = |p: P2| {
                self.walls
                    .iter()
                    .any(|w| geom::point_segment_dist(p, w.a, w.b) <= tol)
            };
            if !(self.walls.iter().any(|w| opening_on_wall(o, w)) || (touches(o.a) && touches(o.b)))
            {
                return Err(err(
                    format!("openings[{i}]"),
                    format!(
                        "{:?} - {:?} lies on no wall; expected an opening in a wall (collinear \
                         with it, or with both ends on walls)",
                        o.a, o.b
                    ),
                ));
            }
            opening.push(lookup(format!("openings[{i}].material"), &o.material)?);
        }
        let mut boxes = Vec::with_capacity(self.boxes.len());
        for (i, b) in self.boxes.iter().enumerate() {
            check_rect(&b.min, &b.max).map_err(|m| err(format!("boxes[{i}]"), m))?;
            if !inside(&b.min) || !inside(&b.max) {
                return Err(err(
                    format!("boxes[{i}]"),
                    format!(
                        "expected the box inside the plan [{:.2}, {:.2}] x [{:.2}, {:.2}], got min {:?} max {:?}",
                        lo[0], hi[0], lo[1], hi[1], b.min, b.max
                    ),
                ));
            }
            if !(b.height > 0.0 && b.height <= self.ceiling_height + tol) {
                return Err(err(
                    format!("boxes[{i}].height"),
                    format!("expected a height in (0, ceiling_height], got {}", b.height),
                ));
            }
            boxes.push(lookup(format!("boxes[{i}].material"), &b.material)?);
        }
        let ceiling = lookup("ceiling_material".into(), &self.ceiling_material)?;
        self.resolved = Resolved {
            table,
            wall,
            opening,
            boxes,
            room_floor,
            ceiling,
            bounds: (lo, hi),
        };
        Ok(())
    }

    /// All materials the scene can reference (built-ins plus custom), indexable by the
    /// `*_material_index` methods.
    pub fn material_table(&self) -> &[Material] {
        &self.resolved.table
    }
    pub fn wall_material(&self, wall: usize) -> &Material {
        &self.resolved.table[self.resolved.wall[wall]]
    }
    pub fn wall_material_index(&self, wall: usize) -> usize {
        self.resolved.wall[wall]
    }
    pub fn opening_material(&self, opening: usize) -> &Material {
        &self.resolved.table[self.resolved.opening[opening]]
    }
    pub fn box_material_index(&self, b: usize) -> usize {
        self.resolved.boxes[b]
    }
    pub fn room_floor_material(&self, room: usize) -> &Material {
        &self.resolved.table[self.resolved.room_floor[room]]
    }
    pub fn room_floor_material_index(&self, room: usize) -> usize {
        self.resolved.room_floor[room]
    }
    pub fn ceiling_material(&self) -> &Material {
        &self.resolved.table[self.resolved.ceiling]
    }
    pub fn ceiling_material_index(&self) -> usize {
        self.resolved.ceiling
    }
    /// Bounding box of all rooms: (min, max).
    pub fn bounds(&self) -> (P2, P2) {
        self.resolved.bounds
    }
    /// The room containing point `p` (first match), if any.
    pub fn room_at(&self, p: P2) -> Option<usize> {
        self.rooms.iter().position(|r| {
            p[0] >= r.min[0] && p[0] <= r.max[0] && p[1] >= r.min[1] && p[1] <= r.max[1]
        })
    }
    /// Floor area in square metres (sum of room rectangles).
    pub fn floor_area(&self) -> f64 {
        self.rooms
            .iter()
            .map(|r| (r.max[0] - r.min[0]) * (r.max[1] - r.min[1]))
            .sum()
    }
}

/// Splits every wall that an opening lies on (collinear with it and overlapping it) into the
/// parts outside the opening, in place of the wall; pieces shorter than [`MIN_WALL_LENGTH`]
/// are dropped. Walls already split around their openings are left as they are, so this is
/// idempotent and a saved scene loads back to the same walls. Non-finite segments are left for
/// the checks that follow to report.
fn split_walls_at_openings(walls: &mut Vec<Wall>, openings: &[Opening]) {
    let tol = 1e-6;
    for o in openings {
        if o.a.iter().chain(o.b.iter()).any(|v| !v.is_finite()) {
            continue;
        }
        let mut out = Vec::with_capacity(walls.len() + 1);
        for w in walls.drain(..) {
            let d = geom::sub(w.b, w.a);
            let len = geom::norm(d);
            let finite = w.a.iter().chain(w.b.iter()).all(|v| v.is_finite());
            if !finite || len < MIN_WALL_LENGTH {
                out.push(w);
                continue;
            }
            let u = geom::scale(d, 1.0 / len);
            let off = |p: P2| geom::cross(u, geom::sub(p, w.a)).abs();
            let at = |p: P2| geom::dot(u, geom::sub(p, w.a));
            let (first, second) = if at(o.a) <= at(o.b) {
                (o.a, o.b)
            } else {
                (o.b, o.a)
            };
            let (t0, t1) = (at(first), at(second));
            if off(o.a) > tol || off(o.b) > tol || t1 <= tol || t0 >= len - tol {
                out.push(w);
                continue;
            }
            // The pieces end exactly at the opening's end points (the jambs).
            let piece = |a: P2, b: P2| Wall {
                a,
                b,
                height: w.height,
                material: w.material.clone(),
            };
            if t0 >= MIN_WALL_LENGTH {
                out.push(piece(w.a, first));
            }
            if len - t1 >= MIN_WALL_LENGTH {
                out.push(piece(second, w.b));
            }
        }
        *walls = out;
    }
}

/// Whether opening `o` lies in wall `w`: both end points on the wall's line, and its extent
/// meeting the wall's (overlapping it before the split, touching a jamb after it).
fn opening_on_wall(o: &Opening, w: &Wall) -> bool {
    let tol = 1e-6;
    let d = geom::sub(w.b, w.a);
    let len = geom::norm(d);
    if len.is_nan() || len < MIN_WALL_LENGTH {
        return false;
    }
    let u = geom::scale(d, 1.0 / len);
    let off = |p: P2| geom::cross(u, geom::sub(p, w.a)).abs();
    let at = |p: P2| geom::dot(u, geom::sub(p, w.a));
    if off(o.a) > tol || off(o.b) > tol {
        return false;
    }
    let (t0, t1) = (at(o.a).min(at(o.b)), at(o.a).max(at(o.b)));
    t1 >= -tol && t0 <= len + tol
}

fn check_segment(a: &P2, b: &P2) -> std::result::Result<(), String> {
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err("expected finite coordinates".into());
    }
    let len = geom::dist(*a, *b);
    if len < MIN_WALL_LENGTH {
        return Err(format!(
            "expected a segment of length >= {MIN_WALL_LENGTH} m, got {len} (a == b?)"
        ));
    }
    Ok(())
}

fn check_rect(min: &P2, max: &P2) -> std::result::Result<(), String> {
    if min.iter().chain(max.iter()).any(|v| !v.is_finite()) {
        return Err("expected finite coordinates".into());
    }
    if !(max[0] > min[0] && max[1] > min[1]) {
        return Err(format!(
            "expected min < max in x and y, got min {min:?} max {max:?}"
        ));
    }
    Ok(())
}

/// The field a serde_json error names ("missing field `walls`" -> "walls"), if any.
pub(crate) fn json_error_field(e: &serde_json::Error) -> Option<String> {
    let msg = e.to_string();
    for key in ["missing field `", "unknown field `", "duplicate field `"] {
        if let Some(rest) = msg.split(key).nth(1) {
            if let Some(name) = rest.split('`').next() {
                return Some(name.to_string());
            }
        }
    }
    None
}
