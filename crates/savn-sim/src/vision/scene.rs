//! A scene prepared for rendering: vertical panels, furniture boxes, rooms and surface styles.

use crate::scene::geom::{self, P2};
use crate::scene::{RoomType, Scene};

use super::texture::Pattern;

/// Semantic classes of the `semantic` image (index = pixel value). Furniture labels the
/// generator uses have their own class; any other box label is `furniture`.
pub const SEMANTIC_CLASSES: &[&str] = &[
    "void",
    "wall",
    "floor",
    "ceiling",
    "door_lintel",
    "furniture",
    "sofa",
    "tv_stand",
    "bookshelf",
    "coffee_table",
    "armchair",
    "counter",
    "fridge",
    "dining_table",
    "bed",
    "wardrobe",
    "nightstand",
    "desk",
    "bathtub",
    "sink",
    "toilet",
    "cabinet",
    "meeting_table",
];

pub(crate) const CLASS_VOID: u8 = 0;
pub(crate) const CLASS_WALL: u8 = 1;
pub(crate) const CLASS_FLOOR: u8 = 2;
pub(crate) const CLASS_CEILING: u8 = 3;
pub(crate) const CLASS_LINTEL: u8 = 4;
const CLASS_FURNITURE: u8 = 5;

/// The semantic class id of a furniture label (`furniture` when not in [`SEMANTIC_CLASSES`]).
pub fn semantic_class(label: &str) -> u8 {
    SEMANTIC_CLASSES
        .iter()
        .skip(CLASS_FURNITURE as usize + 1)
        .position(|&c| c == label)
        .map_or(CLASS_FURNITURE, |i| CLASS_FURNITURE + 1 + i as u8)
}

/// How a surface looks: linear base colour (0..255 per channel), pattern, material id.
#[derive(Clone, Debug)]
pub(crate) struct Surface {
    pub color: [f32; 3],
    pub pattern: Pattern,
    /// Index into the scene's material table (saturated at 255).
    pub material: u8,
}

/// Which dark band a panel draws as a visual cue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Band {
    /// A skirting board at the foot of a wall.
    Skirting,
    /// A door frame at the underside of a lintel.
    Frame,
    /// A contact shadow at the foot of furniture.
    Contact,
}

/// A vertical rectangle standing on segment a-b between heights z0 and z1.
#[derive(Clone, Debug)]
pub(crate) struct Panel {
    pub a: P2,
    pub b: P2,
    pub z0: f64,
    pub z1: f64,
    pub len: f32,
    /// Brightness from the panel's orientation (fixed light direction in the plan).
    pub light: f32,
    pub surface: u16,
    pub class: u8,
    pub band: Band,
    /// For a furniture face: the box it belongs to and its outward normal (back faces are
    /// culled unless the camera is inside the box's footprint).
    pub outward: Option<(u16, P2)>,
}

/// A furniture box (its faces are panels; its top is drawn separately).
#[derive(Clone, Debug)]
pub(crate) struct VBox {
    pub min: P2,
    pub max: P2,
    pub height: f64,
    pub surface: u16,
    pub class: u8,
}

/// A room rectangle with its floor surface.
#[derive(Clone, Debug)]
pub(crate) struct VRoom {
    pub min: P2,
    pub max: P2,
    pub surface: u16,
}

/// A [`Scene`] prepared for the renderer (built once per scene, read-only, shareable).
#[derive(Clone, Debug)]
pub struct VisionScene {
    pub(crate) panels: Vec<Panel>,
    pub(crate) boxes: Vec<VBox>,
    pub(crate) rooms: Vec<VRoom>,
    pub(crate) surfaces: Vec<Surface>,
    pub(crate) ceiling_height: f64,
    pub(crate) ceiling_surface: u16,
    /// Floor outside every room.
    pub(crate) void_floor_surface: u16,
}

/// Direction of the (horizontal component of the) light in the plan.
const LIGHT: P2 = [0.9, 0.435_889_894];

/// Tint blended into a room's floor colour so that room types read differently.
fn room_tint(kind: RoomType) -> [f32; 3] {
    match kind {
        RoomType::LivingRoom => [230.0, 170.0, 110.0],
        RoomType::Kitchen => [235.0, 215.0, 120.0],
        RoomType::Bedroom => [130.0, 150.0, 220.0],
        RoomType::Bathroom => [120.0, 210.0, 215.0],
        RoomType::Corridor => [170.0, 170.0, 170.0],
        RoomType::Office => [130.0, 190.0, 130.0],
        RoomType::MeetingRoom => [190.0, 140.0, 200.0],
        RoomType::HotelRoom => [210.0, 130.0, 130.0],
        RoomType::Lobby => [200.0, 190.0, 160.0],
        RoomType::Room => [200.0, 200.0, 200.0],
    }
}

impl VisionScene {
    /// Prepares `scene`: one panel per wall, per lintel above an opening and per box face.
    pub fn new(scene: &Scene) -> VisionScene {
        let table = scene.material_table();
        let mut surfaces: Vec<Surface> = table
            .iter()
            .enumerate()
            .map(|(i, m)| Surface {
                color: m.color.map(f32::from),
                pattern: Pattern::for_material(&m.name),
                material: i.min(255) as u8,
            })
            .collect();
        let push = |surfaces: &mut Vec<Surface>, s: Surface| -> u16 {
            surfaces.push(s);
            (surfaces.len() - 1) as u16
        };
        let mut panels = Vec::new();
        let panel = |a: P2, b: P2, z0: f64, z1: f64| {
            let d = geom::sub(b, a);
            let len = geom::norm(d);
            let n = [-d[1] / len, d[0] / len];
            let light = 0.62 + 0.38 * geom::dot(n, LIGHT).abs() as f32;
            (len as f32, light, n, z0, z1)
        };
        for (i, w) in scene.walls.iter().enumerate() {
            let (len, light, _, z0, z1) = panel(w.a, w.b, 0.0, w.height);
            panels.push(Panel {
                a: w.a,
                b: w.b,
                z0,
                z1,
                len,
                light,
                surface: scene.wall_material_index(i) as u16,
                class: CLASS_WALL,
                band: Band::Skirting,
                outward: None,
            });
        }
        for (i, o) in scene.openings.iter().enumerate() {
            if o.height >= scene.ceiling_height {
                continue;
            }
            let (len, light, _, z0, z1) = panel(o.a, o.b, o.height, scene.ceiling_height);
            let m = table
                .iter()
                .position(|t| t.name == scene.opening_material(i).name)
                .unwrap_or(0);
            panels.push(Panel {
                a: o.a,
                b: o.b,
                z0,
                z1,
                len,
                light,
                surface: m as u16,
                class: CLASS_LINTEL,
                band: Band::Frame,
                outward: None,
            });
        }
        let mut boxes = Vec::with_capacity(scene.boxes.len());
        for (i, b) in scene.boxes.iter().enumerate() {
            let class = semantic_class(&b.label);
            let surface = scene.box_material_index(i) as u16;
            // Counter-clockwise edges: the outward normal is the edge direction turned right.
            for (a, e) in geom::rect_edges(b.min, b.max) {
                let (len, light, n, z0, z1) = panel(a, e, 0.0, b.height);
                panels.push(Panel {
                    a,
                    b: e,
                    z0,
                    z1,
                    len,
                    light,
                    surface,
                    class,
                    band: Band::Contact,
                    outward: Some((i as u16, [-n[0], -n[1]])),
                });
            }
            boxes.push(VBox {
                min: b.min,
                max: b.max,
                height: b.height,
                surface,
                class,
            });
        }
        let mut rooms = Vec::with_capacity(scene.rooms.len());
        for (i, r) in scene.rooms.iter().enumerate() {
            let base = &surfaces[scene.room_floor_material_index(i)];
            let tint = room_tint(r.kind);
            let mut color = [0.0f32; 3];
            for k in 0..3 {
                color[k] = 0.8 * base.color[k] + 0.2 * tint[k];
            }
            let s = Surface {
                color,
                pattern: base.pattern,
                material: base.material,
            };
            let surface = push(&mut surfaces, s);
            rooms.push(VRoom {
                min: r.min,
                max: r.max,
                surface,
            });
        }
        let void_floor_surface = push(
            &mut surfaces,
            Surface {
                color: [90.0, 90.0, 95.0],
                pattern: Pattern::Noise {
                    cell: 0.5,
                    amp: 0.1,
                },
                material: 255,
            },
        );
        VisionScene {
            panels,
            boxes,
            rooms,
            surfaces,
            ceiling_height: scene.ceiling_height,
            ceiling_surface: scene.ceiling_material_index() as u16,
            void_floor_surface,
        }
    }

    /// Number of vertical panels (walls, lintels, box faces).
    pub fn num_panels(&self) -> usize {
        self.panels.len()
    }
    pub fn ceiling_height(&self) -> f64 {
        self.ceiling_height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_of_labels() {
        assert_eq!(SEMANTIC_CLASSES[semantic_class("sofa") as usize], "sofa");
        assert_eq!(
            SEMANTIC_CLASSES[semantic_class("toilet") as usize],
            "toilet"
        );
        assert_eq!(semantic_class("spaceship"), CLASS_FURNITURE);
        assert_eq!(SEMANTIC_CLASSES[CLASS_LINTEL as usize], "door_lintel");
    }

    #[test]
    fn panels_of_a_generated_scene() {
        use crate::scene::generate::{generate, LayoutKind};
        let s = generate(LayoutKind::Apartment, 3, "t").unwrap();
        let v = VisionScene::new(&s);
        let lintels = s
            .openings
            .iter()
            .filter(|o| o.height < s.ceiling_height)
            .count();
        assert_eq!(v.panels.len(), s.walls.len() + lintels + 4 * s.boxes.len());
        assert_eq!(v.rooms.len(), s.rooms.len());
        // Box faces point away from their box's centre.
        for p in v.panels.iter().filter(|p| p.outward.is_some()) {
            let (b, n) = p.outward.unwrap();
            let bx = &v.boxes[b as usize];
            let c = [(bx.min[0] + bx.max[0]) / 2.0, (bx.min[1] + bx.max[1]) / 2.0];
            let mid = [(p.a[0] + p.b[0]) / 2.0, (p.a[1] + p.b[1]) / 2.0];
            assert!(geom::dot(geom::sub(mid, c), n) > 0.0);
        }
    }
}
