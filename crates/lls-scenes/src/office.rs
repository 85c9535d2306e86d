//! `office-floor`: a floor of rooms joined by doorways, with furniture and
//! one small area light per room.
//!
//! The solid (walls, floor slab, ceiling slab) is modelled by its boundary:
//! the faces of the air cavity, facing into the rooms and door passages, and
//! an outer skin facing outwards. A wall between two rooms is thus a slab
//! whose two faces face into the two rooms. Wall faces are split into a grid
//! at the door edges and the door height on every wall, and floors and
//! ceilings are fans around the room centre through every edge point, so
//! all faces of the structure share vertices along their edges and the whole
//! mesh is closed (every directed edge has exactly one opposite partner).
//!
//! The door layout is a random spanning tree of the room grid (so every room
//! is reachable) plus a fraction of the remaining walls, from the seed by a
//! counter-based hash. Furniture keeps clear of the lines from each room's
//! centre to its doors, where the camera walks.

use std::fmt::Write as _;

use crate::geom::segment_rect_dist;
use crate::mesh::{Mesh, P, metres};
use crate::view::{self, View};
use crate::{GenError, hash, uniform};

/// The generator's parameters (lengths in millimetres).
#[derive(Clone, Debug, PartialEq)]
pub struct OfficeParams {
    /// Rooms along x.
    pub nx: usize,
    /// Rooms along z.
    pub nz: usize,
    /// Room pitch (wall centre to wall centre).
    pub room: i64,
    /// Room height (floor to ceiling).
    pub height: i64,
    /// Wall thickness.
    pub wall: i64,
    /// Floor and ceiling slab thickness (below the floor, above the ceiling).
    pub slab: i64,
    /// Door opening width.
    pub door_width: i64,
    /// Door opening height.
    pub door_height: i64,
    /// Largest offset of a door centre from the middle of its wall.
    pub door_jitter: i64,
    /// Fraction of the walls not on the spanning tree that also get a door.
    pub extra_doors: f64,
    /// Side of the square light fixture.
    pub light_size: i64,
    /// Mean emitted radiance of the lights (per channel).
    pub light_ke: f64,
    /// The seed of the layout.
    pub seed: u64,
}

impl Default for OfficeParams {
    fn default() -> Self {
        OfficeParams {
            nx: 10,
            nz: 10,
            room: 4000,
            height: 3000,
            wall: 150,
            slab: 200,
            door_width: 1000,
            door_height: 2100,
            door_jitter: 800,
            extra_doors: 0.35,
            light_size: 600,
            light_ke: 10.0,
            seed: 5,
        }
    }
}

/// A door opening: its span `(lo, hi)` along the wall, in absolute mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Door {
    /// Start of the opening along the wall.
    pub lo: i64,
    /// End of the opening along the wall.
    pub hi: i64,
}

/// One box of furniture (a desk top, a leg, a cabinet).
#[derive(Clone, Debug, PartialEq)]
pub struct Item {
    /// The room it stands in.
    pub room: usize,
    /// Minimum corner.
    pub min: P,
    /// Maximum corner.
    pub max: P,
    /// Material index in the mesh.
    pub material: usize,
}

/// A light fixture: a closed box whose bottom face emits.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    /// The room it lights.
    pub room: usize,
    /// Minimum corner.
    pub min: P,
    /// Maximum corner.
    pub max: P,
    /// Emitted radiance of the bottom face.
    pub ke: [f64; 3],
}

/// What is at a point of the floor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Place {
    /// Outside the building.
    Outside,
    /// Inside a wall, floor or ceiling slab.
    Solid,
    /// Free space in room `i + nx * j`.
    Room(usize),
    /// Free space in a door passage.
    Door,
    /// Inside a piece of furniture.
    Furniture,
    /// Inside a light fixture.
    Fixture,
}

impl Place {
    /// Whether a camera may be here.
    pub fn is_free(self) -> bool {
        matches!(self, Place::Room(_) | Place::Door)
    }
}

/// Material indices of the structure.
pub const WALL: usize = 0;
/// Floor material.
pub const FLOOR: usize = 1;
/// Ceiling material.
pub const CEILING: usize = 2;
/// Outer skin material.
pub const EXTERIOR: usize = 3;
const WOOD: usize = 4;
const METAL: usize = 5;
const CABINETS: [usize; 3] = [6, 7, 8];
const FIXTURE: usize = 9;
/// Index of the first light material (one per room, in room order).
pub const FIRST_LIGHT: usize = 10;

/// The layout: doors, furniture and lights.
#[derive(Clone, Debug)]
pub struct Layout {
    /// The parameters.
    pub p: OfficeParams,
    /// Doors in the walls perpendicular to x at `x = line * room`, index
    /// `(line - 1) + (nx - 1) * j` for `line` in `1..nx`.
    pub doors_x: Vec<Option<Door>>,
    /// Doors in the walls perpendicular to z at `z = line * room`, index
    /// `i + nx * (line - 1)` for `line` in `1..nz`.
    pub doors_z: Vec<Option<Door>>,
    /// Furniture boxes.
    pub items: Vec<Item>,
    /// Per room, the indices of its furniture boxes.
    pub items_by_room: Vec<Vec<usize>>,
    /// One light per room, in room order.
    pub lights: Vec<Light>,
}

fn find(parent: &mut [usize], mut a: usize) -> usize {
    while parent[a] != a {
        parent[a] = parent[parent[a]];
        a = parent[a];
    }
    a
}

fn param(key: &'static str, message: String) -> GenError {
    GenError::Param { key, message }
}

impl OfficeParams {
    /// Checks that the parameters give a valid floor.
    pub fn validate(&self) -> Result<(), GenError> {
        let p = self;
        if p.nx == 0 || p.nz == 0 || p.nx > 100 || p.nz > 100 {
            return Err(param(
                "nx/nz",
                format!("{} x {} rooms: each must be 1..=100", p.nx, p.nz),
            ));
        }
        if p.wall < 20 || p.wall % 2 != 0 {
            return Err(param(
                "wall",
                format!("{} mm: must be even and >= 20", p.wall),
            ));
        }
        if p.slab <= 0 {
            return Err(param("slab", format!("{} mm: must be positive", p.slab)));
        }
        if p.door_width < 600 || p.door_width % 2 != 0 {
            return Err(param(
                "door_width",
                format!("{} mm: must be even and >= 600", p.door_width),
            ));
        }
        if p.door_jitter < 0 || p.door_jitter % 50 != 0 {
            return Err(param(
                "door_jitter",
                format!(
                    "{} mm: must be a non-negative multiple of 50",
                    p.door_jitter
                ),
            ));
        }
        if p.room % 2 != 0 || p.room / 2 - p.door_jitter - p.door_width / 2 < p.wall / 2 + 100 {
            return Err(param(
                "room",
                format!(
                    "{} mm: too small for {} mm doors moved up to {} mm (or odd)",
                    p.room, p.door_width, p.door_jitter
                ),
            ));
        }
        if p.room < 3000 {
            return Err(param(
                "room",
                format!("{} mm: must be at least 3000 for the furniture", p.room),
            ));
        }
        if p.door_height < 1900 || p.height < p.door_height + 300 {
            return Err(param(
                "door_height",
                format!(
                    "{} mm in a {} mm room: need door >= 1900 and 300 mm above",
                    p.door_height, p.height
                ),
            ));
        }
        if p.light_size < 100 || p.light_size % 2 != 0 || p.light_size > p.room / 2 {
            return Err(param(
                "light_size",
                format!("{} mm: must be even, >= 100 and <= room/2", p.light_size),
            ));
        }
        if !(p.light_ke.is_finite() && p.light_ke > 0.0) {
            return Err(param(
                "light_ke",
                format!("{}: must be positive and finite", p.light_ke),
            ));
        }
        if !(0.0..=1.0).contains(&p.extra_doors) {
            return Err(param(
                "extra_doors",
                format!("{}: must be in [0, 1]", p.extra_doors),
            ));
        }
        Ok(())
    }
}

/// The four sides of a room.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    MinusX,
    PlusX,
    MinusZ,
    PlusZ,
}

const SIDES: [Side; 4] = [Side::MinusZ, Side::PlusX, Side::PlusZ, Side::MinusX];

impl Layout {
    /// Lays out doors, furniture and lights.
    pub fn new(p: &OfficeParams) -> Result<Layout, GenError> {
        p.validate()?;
        let (nx, nz) = (p.nx, p.nz);
        // Edges of the room graph: x-walls first, then z-walls.
        let n_x = (nx - 1) * nz;
        let n_z = nx * (nz - 1);
        let rooms_of = |e: usize| -> (usize, usize) {
            if e < n_x {
                let (line, j) = (e % (nx - 1) + 1, e / (nx - 1));
                (line - 1 + nx * j, line + nx * j)
            } else {
                let f = e - n_x;
                let (i, line) = (f % nx, f / nx + 1);
                (i + nx * (line - 1), i + nx * line)
            }
        };
        let mut order: Vec<usize> = (0..n_x + n_z).collect();
        order.sort_by_key(|&e| (hash(p.seed, 1, e as u64), e));
        let mut parent: Vec<usize> = (0..nx * nz).collect();
        let mut has_door = vec![false; n_x + n_z];
        for &e in &order {
            let (a, b) = rooms_of(e);
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent[ra] = rb;
                has_door[e] = true;
            } else if uniform(p.seed, 2, e as u64) < p.extra_doors {
                has_door[e] = true;
            }
        }
        let steps = (p.door_jitter / 50) as u64;
        let door = |e: usize, cell: usize| -> Door {
            let k = (hash(p.seed, 3, e as u64) % (2 * steps + 1)) as i64 - steps as i64;
            let centre = cell as i64 * p.room + p.room / 2 + 50 * k;
            Door {
                lo: centre - p.door_width / 2,
                hi: centre + p.door_width / 2,
            }
        };
        let doors_x = (0..n_x)
            .map(|e| has_door[e].then(|| door(e, e / (nx - 1))))
            .collect();
        let doors_z = (0..n_z)
            .map(|f| has_door[n_x + f].then(|| door(n_x + f, f % nx)))
            .collect();
        let mut layout = Layout {
            p: p.clone(),
            doors_x,
            doors_z,
            items: Vec::new(),
            items_by_room: vec![Vec::new(); nx * nz],
            lights: Vec::new(),
        };
        for r in 0..nx * nz {
            layout.furnish(r);
            layout.light(r);
        }
        Ok(layout)
    }

    /// The number of rooms.
    pub fn rooms(&self) -> usize {
        self.p.nx * self.p.nz
    }

    /// The door in the wall perpendicular to x at `x = line * room`, row `j`.
    pub fn door_x(&self, line: usize, j: usize) -> Option<Door> {
        if line == 0 || line >= self.p.nx || j >= self.p.nz {
            return None;
        }
        self.doors_x[(line - 1) + (self.p.nx - 1) * j]
    }

    /// The door in the wall perpendicular to z at `z = line * room`, column `i`.
    pub fn door_z(&self, i: usize, line: usize) -> Option<Door> {
        if line == 0 || line >= self.p.nz || i >= self.p.nx {
            return None;
        }
        self.doors_z[i + self.p.nx * (line - 1)]
    }

    /// The interior rectangle `(x0, z0, x1, z1)` of room `r`.
    pub fn interior(&self, r: usize) -> (i64, i64, i64, i64) {
        let (i, j) = ((r % self.p.nx) as i64, (r / self.p.nx) as i64);
        let (rm, h) = (self.p.room, self.p.wall / 2);
        (i * rm + h, j * rm + h, (i + 1) * rm - h, (j + 1) * rm - h)
    }

    /// The centre of room `r` in plan (x, z).
    pub fn centre(&self, r: usize) -> (i64, i64) {
        let (x0, z0, x1, z1) = self.interior(r);
        ((x0 + x1) / 2, (z0 + z1) / 2)
    }

    fn side_door(&self, r: usize, side: Side) -> Option<Door> {
        let (i, j) = (r % self.p.nx, r / self.p.nx);
        match side {
            Side::MinusX => self.door_x(i, j),
            Side::PlusX => self.door_x(i + 1, j),
            Side::MinusZ => self.door_z(i, j),
            Side::PlusZ => self.door_z(i, j + 1),
        }
    }

    fn neighbour(&self, r: usize, side: Side) -> usize {
        match side {
            Side::MinusX => r - 1,
            Side::PlusX => r + 1,
            Side::MinusZ => r - self.p.nx,
            Side::PlusZ => r + self.p.nx,
        }
    }

    /// The rooms joined to room `r` by a door, each with the door's centre
    /// on the wall's mid-plane (x, z).
    pub fn exits(&self, r: usize) -> Vec<(usize, (i64, i64))> {
        let (i, j) = ((r % self.p.nx) as i64, (r / self.p.nx) as i64);
        let rm = self.p.room;
        let mut out = Vec::new();
        for side in SIDES {
            if let Some(d) = self.side_door(r, side) {
                let mid = (d.lo + d.hi) / 2;
                let point = match side {
                    Side::MinusX => (i * rm, mid),
                    Side::PlusX => ((i + 1) * rm, mid),
                    Side::MinusZ => (mid, j * rm),
                    Side::PlusZ => (mid, (j + 1) * rm),
                };
                out.push((self.neighbour(r, side), point));
            }
        }
        out
    }

    fn furnish(&mut self, r: usize) {
        let p = self.p.clone();
        let (x0, z0, x1, z1) = self.interior(r);
        let (cx, cz) = self.centre(r);
        let keep = 650.0;
        let paths: Vec<([f64; 2], [f64; 2])> = self
            .exits(r)
            .iter()
            .map(|&(_, (x, z))| ([cx as f64, cz as f64], [x as f64, z as f64]))
            .collect();
        // Footprints placed so far: (lo, hi) in plan.
        let mut placed: Vec<([i64; 2], [i64; 2])> = Vec::new();
        // Two desks, a square table, two cabinets, a third desk.
        let kinds = [0u8, 0, 1, 2, 2, 0];
        for (k, &kind) in kinds.iter().enumerate() {
            let stream = 100 + (r as u64) * 16 + k as u64;
            for attempt in 0..32u64 {
                let u = |c: u64| uniform(p.seed, stream, attempt * 8 + c);
                let pick =
                    |lo: i64, hi: i64, v: f64| lo + (((hi - lo) as f64 * v) as i64 / 10) * 10;
                let (lo, hi, height) = match kind {
                    0 | 1 => {
                        let (mut w, mut d) = if kind == 0 { (1400, 700) } else { (900, 900) };
                        if u(0) < 0.5 {
                            std::mem::swap(&mut w, &mut d);
                        }
                        let x = pick(x0 + 60, x1 - 60 - w, u(1));
                        let z = pick(z0 + 60, z1 - 60 - d, u(2));
                        ([x, z], [x + w, z + d], 750)
                    }
                    _ => {
                        let (along, deep) = (800, 450);
                        let height = 1000 + 100 * ((u(3) * 10.0) as i64);
                        let gap = 40;
                        match (u(0) * 4.0) as u32 {
                            0 => {
                                let x = pick(x0 + gap, x1 - gap - along, u(1));
                                ([x, z0 + gap], [x + along, z0 + gap + deep], height)
                            }
                            1 => {
                                let x = pick(x0 + gap, x1 - gap - along, u(1));
                                ([x, z1 - gap - deep], [x + along, z1 - gap], height)
                            }
                            2 => {
                                let z = pick(z0 + gap, z1 - gap - along, u(1));
                                ([x0 + gap, z], [x0 + gap + deep, z + along], height)
                            }
                            _ => {
                                let z = pick(z0 + gap, z1 - gap - along, u(1));
                                ([x1 - gap - deep, z], [x1 - gap, z + along], height)
                            }
                        }
                    }
                };
                let lof = [lo[0] as f64, lo[1] as f64];
                let hif = [hi[0] as f64, hi[1] as f64];
                if paths
                    .iter()
                    .any(|&(a, b)| segment_rect_dist(a, b, lof, hif) < keep)
                {
                    continue;
                }
                let gap = 100;
                if placed.iter().any(|&(a, b)| {
                    lo[0] < b[0] + gap
                        && a[0] < hi[0] + gap
                        && lo[1] < b[1] + gap
                        && a[1] < hi[1] + gap
                }) {
                    continue;
                }
                placed.push((lo, hi));
                if kind == 2 {
                    let mat = CABINETS[(hash(p.seed, stream, 1000) % 3) as usize];
                    self.push_item(r, [lo[0], 0, lo[1]], [hi[0], height, hi[1]], mat);
                } else {
                    let (top, leg, inset) = (30, 50, 40);
                    self.push_item(
                        r,
                        [lo[0], height - top, lo[1]],
                        [hi[0], height, hi[1]],
                        WOOD,
                    );
                    for (lx, lz) in [(false, false), (true, false), (true, true), (false, true)] {
                        let x = if lx {
                            hi[0] - inset - leg
                        } else {
                            lo[0] + inset
                        };
                        let z = if lz {
                            hi[1] - inset - leg
                        } else {
                            lo[1] + inset
                        };
                        self.push_item(r, [x, 0, z], [x + leg, height - top, z + leg], METAL);
                    }
                }
                break;
            }
        }
    }

    fn push_item(&mut self, room: usize, min: P, max: P, material: usize) {
        self.items_by_room[room].push(self.items.len());
        self.items.push(Item {
            room,
            min,
            max,
            material,
        });
    }

    fn light(&mut self, r: usize) {
        let p = &self.p;
        let (cx, cz) = self.centre(r);
        let h = p.light_size / 2;
        let a = 2.0 * uniform(p.seed, 4, r as u64) - 1.0;
        let b = 2.0 * uniform(p.seed, 5, r as u64) - 1.0;
        let s = p.light_ke * (1.0 + 0.05 * b);
        let ke = [s * (1.0 + 0.08 * a), s, s * (1.0 - 0.08 * a)];
        self.lights.push(Light {
            room: r,
            min: [cx - h, p.height - 70, cz - h],
            max: [cx + h, p.height - 20, cz + h],
            ke,
        });
    }

    /// What the structure (walls, slabs, door passages; no furniture) has at
    /// `q` (millimetres).
    pub fn classify_structure(&self, q: [f64; 3]) -> Place {
        let p = &self.p;
        let (w, d) = ((p.nx as i64 * p.room) as f64, (p.nz as i64 * p.room) as f64);
        let half = (p.wall / 2) as f64;
        let (rm, hgt) = (p.room as f64, p.height as f64);
        let [x, y, z] = q;
        if x < -half || x > w + half || z < -half || z > d + half {
            return Place::Outside;
        }
        if y < -(p.slab as f64) || y > hgt + p.slab as f64 {
            return Place::Outside;
        }
        if y <= 0.0 || y >= hgt {
            return Place::Solid;
        }
        let lx = (x / rm).round();
        let lz = (z / rm).round();
        let in_x = (x - lx * rm).abs() < half;
        let in_z = (z - lz * rm).abs() < half;
        let i = ((x / rm).floor().max(0.0) as usize).min(p.nx - 1);
        let j = ((z / rm).floor().max(0.0) as usize).min(p.nz - 1);
        let through = |door: Option<Door>, s: f64| {
            door.is_some_and(|dr| s > dr.lo as f64 && s < dr.hi as f64 && y < p.door_height as f64)
        };
        match (in_x, in_z) {
            (true, true) => Place::Solid,
            (true, false) => {
                if through(self.door_x(lx as usize, j), z) {
                    Place::Door
                } else {
                    Place::Solid
                }
            }
            (false, true) => {
                if through(self.door_z(i, lz as usize), x) {
                    Place::Door
                } else {
                    Place::Solid
                }
            }
            (false, false) => Place::Room(i + p.nx * j),
        }
    }

    /// What is at `q` (millimetres), furniture and fixtures included.
    pub fn classify(&self, q: [f64; 3]) -> Place {
        let place = self.classify_structure(q);
        let Place::Room(r) = place else {
            return place;
        };
        let inside =
            |min: P, max: P| (0..3).all(|k| q[k] >= min[k] as f64 && q[k] <= max[k] as f64);
        if self.items_by_room[r]
            .iter()
            .any(|&k| inside(self.items[k].min, self.items[k].max))
        {
            return Place::Furniture;
        }
        if inside(self.lights[r].min, self.lights[r].max) {
            return Place::Fixture;
        }
        place
    }

    /// Whether a camera at `q` keeps `r` millimetres of free space around it
    /// (the point and 10 points on a sphere of radius `r` are free).
    pub fn clear(&self, q: [f64; 3], r: f64) -> bool {
        let s = r * std::f64::consts::FRAC_1_SQRT_2;
        let offsets = [
            [0.0, 0.0, 0.0],
            [r, 0.0, 0.0],
            [-r, 0.0, 0.0],
            [0.0, 0.0, r],
            [0.0, 0.0, -r],
            [0.0, r, 0.0],
            [0.0, -r, 0.0],
            [s, 0.0, s],
            [s, 0.0, -s],
            [-s, 0.0, s],
            [-s, 0.0, -s],
        ];
        offsets.iter().all(|o| {
            self.classify([q[0] + o[0], q[1] + o[1], q[2] + o[2]])
                .is_free()
        })
    }

    /// The rooms a horizontal sight line from `q` along `dir` crosses before
    /// it meets anything solid, and its free length (mm).
    fn sight(&self, q: [f64; 3], dir: [f64; 2]) -> (usize, f64) {
        let step = 25.0;
        let mut seen: Vec<usize> = Vec::new();
        let mut t = 0.0;
        let limit = (self.p.nx.max(self.p.nz) as i64 * self.p.room) as f64 * 1.5;
        while t < limit {
            let place = self.classify([q[0] + dir[0] * t, q[1], q[2] + dir[1] * t]);
            match place {
                Place::Room(r) => {
                    if !seen.contains(&r) {
                        seen.push(r);
                    }
                }
                Place::Door => {}
                _ => break,
            }
            t += step;
        }
        (seen.len(), t)
    }

    /// The camera: the view at eye height seeing through the most rooms.
    pub fn camera(&self) -> Result<View, GenError> {
        let eye_y = 1600.0;
        let rm = self.p.room as f64;
        let mut best: Option<((usize, i64), View)> = None;
        for r in 0..self.rooms() {
            let (i, j) = ((r % self.p.nx) as f64, (r / self.p.nx) as f64);
            for ox in [0.15, 0.5, 0.85] {
                for oz in [0.15, 0.5, 0.85] {
                    let eye = [(i + ox) * rm, eye_y, (j + oz) * rm];
                    if !self.clear(eye, 300.0) {
                        continue;
                    }
                    for axis in 0..4 {
                        for tilt in [-16.0f64, -8.0, 0.0, 8.0, 16.0] {
                            let a = (axis as f64 * 90.0 + tilt).to_radians();
                            let dir = [a.cos(), a.sin()];
                            let (rooms, len) = self.sight(eye, dir);
                            let score = (rooms, len as i64);
                            if best.as_ref().is_none_or(|(s, _)| score > *s) {
                                let target =
                                    [eye[0] + dir[0] * 4000.0, 1400.0, eye[2] + dir[1] * 4000.0];
                                let view = View {
                                    eye: eye.map(|c| c / 1000.0),
                                    target: target.map(|c| c / 1000.0),
                                    fov_y_deg: 60.0,
                                };
                                best = Some((score, view));
                            }
                        }
                    }
                }
            }
        }
        best.map(|(_, v)| v).ok_or_else(|| GenError::Placement {
            what: "office-floor camera".into(),
            message: "no eye position with 300 mm clearance".into(),
        })
    }

    /// The walkthrough: from the camera's room through doorways to a room
    /// `depth` doors away (or the farthest reachable), keyframes at room
    /// centres and door centres, eye height 1.6 m.
    pub fn walk(&self, start: usize, depth: usize, frames: u32) -> view::Path {
        let n = self.rooms();
        let mut prev = vec![usize::MAX; n];
        let mut dist = vec![usize::MAX; n];
        let mut queue = std::collections::VecDeque::from([start]);
        dist[start] = 0;
        let mut end = start;
        while let Some(r) = queue.pop_front() {
            if dist[r] > dist[end] {
                end = r;
            }
            if dist[r] == depth {
                break;
            }
            for (nb, _) in self.exits(r) {
                if dist[nb] == usize::MAX {
                    dist[nb] = dist[r] + 1;
                    prev[nb] = r;
                    queue.push_back(nb);
                }
            }
        }
        let mut route = vec![end];
        while let Some(&r) = route.last() {
            if r == start {
                break;
            }
            route.push(prev[r]);
        }
        route.reverse();
        let mut points: Vec<[f64; 2]> = Vec::new();
        for (k, &r) in route.iter().enumerate() {
            let (cx, cz) = self.centre(r);
            points.push([cx as f64, cz as f64]);
            if let Some(&next) = route.get(k + 1)
                && let Some((_, (x, z))) = self.exits(r).into_iter().find(|&(nb, _)| nb == next)
            {
                points.push([x as f64, z as f64]);
            }
        }
        let keys = (0..points.len())
            .map(|k| {
                let a = points[k.saturating_sub(1)];
                let b = points[(k + 1).min(points.len() - 1)];
                let mut d = [b[0] - a[0], b[1] - a[1]];
                let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
                d = if len > 0.0 {
                    [d[0] / len, d[1] / len]
                } else {
                    [1.0, 0.0]
                };
                let e = points[k];
                View {
                    eye: [e[0] / 1000.0, 1.6, e[1] / 1000.0],
                    target: [
                        (e[0] + 3000.0 * d[0]) / 1000.0,
                        1.5,
                        (e[1] + 3000.0 * d[1]) / 1000.0,
                    ],
                    fov_y_deg: 60.0,
                }
            })
            .collect();
        view::Path {
            frames,
            width: 320,
            height: 240,
            keys,
        }
    }

    /// The mesh of the floor.
    pub fn mesh(&self) -> Mesh {
        let p = &self.p;
        let mut m = Mesh::default();
        m.material("wall", [0.7, 0.7, 0.7], [0.0; 3]);
        m.material("floor", [0.45, 0.4, 0.35], [0.0; 3]);
        m.material("ceiling", [0.75, 0.75, 0.75], [0.0; 3]);
        m.material("exterior", [0.5, 0.5, 0.5], [0.0; 3]);
        m.material("wood", [0.55, 0.4, 0.25], [0.0; 3]);
        m.material("metal", [0.35, 0.35, 0.38], [0.0; 3]);
        m.material("cabinet_blue", [0.3, 0.35, 0.5], [0.0; 3]);
        m.material("cabinet_green", [0.35, 0.5, 0.35], [0.0; 3]);
        m.material("cabinet_red", [0.55, 0.32, 0.3], [0.0; 3]);
        m.material("fixture", [0.8, 0.8, 0.8], [0.0; 3]);
        for l in &self.lights {
            let (i, j) = (l.room % p.nx, l.room / p.nx);
            m.material(&format!("light_{i}_{j}"), [0.8, 0.8, 0.8], l.ke);
        }
        let (hgt, dh) = (p.height, p.door_height);
        for r in 0..self.rooms() {
            let (x0, z0, x1, z1) = self.interior(r);
            // The boundary ring in plan, counter-clockwise seen from above
            // is not needed: `fan` orients every triangle.
            let mut ring: Vec<[i64; 2]> = Vec::new();
            for side in SIDES {
                let door = self.side_door(r, side);
                let (start, mut splits): ([i64; 2], Vec<[i64; 2]>) = match side {
                    Side::MinusZ => (
                        [x0, z0],
                        door.map_or(vec![], |d| vec![[d.lo, z0], [d.hi, z0]]),
                    ),
                    Side::PlusX => (
                        [x1, z0],
                        door.map_or(vec![], |d| vec![[x1, d.lo], [x1, d.hi]]),
                    ),
                    Side::PlusZ => (
                        [x1, z1],
                        door.map_or(vec![], |d| vec![[d.hi, z1], [d.lo, z1]]),
                    ),
                    Side::MinusX => (
                        [x0, z1],
                        door.map_or(vec![], |d| vec![[x0, d.hi], [x0, d.lo]]),
                    ),
                };
                ring.push(start);
                ring.append(&mut splits);
                // The wall face of this side: columns along the wall, rows at
                // the door height.
                let (s0, s1) = match side {
                    Side::MinusZ | Side::PlusZ => (x0, x1),
                    Side::MinusX | Side::PlusX => (z0, z1),
                };
                let cols: Vec<i64> = match door {
                    Some(d) => vec![s0, d.lo, d.hi, s1],
                    None => vec![s0, s1],
                };
                let rows = [0, dh, hgt];
                let at = |s: i64, y: i64| -> P {
                    match side {
                        Side::MinusZ => [s, y, z0],
                        Side::PlusZ => [s, y, z1],
                        Side::MinusX => [x0, y, s],
                        Side::PlusX => [x1, y, s],
                    }
                };
                let normal: P = match side {
                    Side::MinusZ => [0, 0, 1],
                    Side::PlusZ => [0, 0, -1],
                    Side::MinusX => [1, 0, 0],
                    Side::PlusX => [-1, 0, 0],
                };
                for c in 0..cols.len() - 1 {
                    for rw in 0..2 {
                        if door.is_some() && c == 1 && rw == 0 {
                            continue;
                        }
                        let (sa, sb, ya, yb) = (cols[c], cols[c + 1], rows[rw], rows[rw + 1]);
                        m.quad(
                            WALL,
                            [at(sa, ya), at(sb, ya), at(sb, yb), at(sa, yb)],
                            normal,
                        );
                    }
                }
            }
            let (cx, cz) = self.centre(r);
            let floor: Vec<P> = ring.iter().map(|q| [q[0], 0, q[1]]).collect();
            let ceiling: Vec<P> = ring.iter().map(|q| [q[0], hgt, q[1]]).collect();
            m.fan(FLOOR, [cx, 0, cz], &floor, [0, 1, 0]);
            m.fan(CEILING, [cx, hgt, cz], &ceiling, [0, -1, 0]);
        }
        // Door passages through the wall thickness.
        let half = p.wall / 2;
        for line in 1..p.nx {
            for j in 0..p.nz {
                if let Some(d) = self.door_x(line, j) {
                    let x = line as i64 * p.room;
                    let (xa, xb) = (x - half, x + half);
                    m.quad(
                        FLOOR,
                        [[xa, 0, d.lo], [xb, 0, d.lo], [xb, 0, d.hi], [xa, 0, d.hi]],
                        [0, 1, 0],
                    );
                    m.quad(
                        WALL,
                        [
                            [xa, dh, d.lo],
                            [xb, dh, d.lo],
                            [xb, dh, d.hi],
                            [xa, dh, d.hi],
                        ],
                        [0, -1, 0],
                    );
                    for (z, n) in [(d.lo, 1), (d.hi, -1)] {
                        m.quad(
                            WALL,
                            [[xa, 0, z], [xb, 0, z], [xb, dh, z], [xa, dh, z]],
                            [0, 0, n],
                        );
                    }
                }
            }
        }
        for line in 1..p.nz {
            for i in 0..p.nx {
                if let Some(d) = self.door_z(i, line) {
                    let z = line as i64 * p.room;
                    let (za, zb) = (z - half, z + half);
                    m.quad(
                        FLOOR,
                        [[d.lo, 0, za], [d.lo, 0, zb], [d.hi, 0, zb], [d.hi, 0, za]],
                        [0, 1, 0],
                    );
                    m.quad(
                        WALL,
                        [
                            [d.lo, dh, za],
                            [d.lo, dh, zb],
                            [d.hi, dh, zb],
                            [d.hi, dh, za],
                        ],
                        [0, -1, 0],
                    );
                    for (x, n) in [(d.lo, 1), (d.hi, -1)] {
                        m.quad(
                            WALL,
                            [[x, 0, za], [x, 0, zb], [x, dh, zb], [x, dh, za]],
                            [n, 0, 0],
                        );
                    }
                }
            }
        }
        // The outer skin of the building.
        let (w, d) = (p.nx as i64 * p.room, p.nz as i64 * p.room);
        m.boxed(
            [EXTERIOR; 6],
            [-half, -p.slab, -half],
            [w + half, hgt + p.slab, d + half],
        );
        for it in &self.items {
            m.boxed([it.material; 6], it.min, it.max);
        }
        for l in &self.lights {
            let e = FIRST_LIGHT + l.room;
            m.boxed(
                [FIXTURE, FIXTURE, e, FIXTURE, FIXTURE, FIXTURE],
                l.min,
                l.max,
            );
        }
        m
    }
}

/// The generated office floor: layout, mesh and views.
#[derive(Clone, Debug)]
pub struct Office {
    /// The layout.
    pub layout: Layout,
    /// The mesh.
    pub mesh: Mesh,
    /// The camera (`camera.json`).
    pub camera: View,
    /// The walkthrough (`path.json`).
    pub path: view::Path,
}

/// Generates the office floor.
pub fn generate(p: &OfficeParams) -> Result<Office, GenError> {
    let layout = Layout::new(p)?;
    let mesh = layout.mesh();
    let camera = layout.camera()?;
    let rm = p.room as f64;
    let start = {
        let (i, j) = (
            (camera.eye[0] * 1000.0 / rm) as usize,
            (camera.eye[2] * 1000.0 / rm) as usize,
        );
        i.min(p.nx - 1) + p.nx * j.min(p.nz - 1)
    };
    let path = layout.walk(start, 5, 24);
    for (k, (eye, _)) in path.samples(4000).iter().enumerate() {
        if !layout.clear(eye.map(|c| c * 1000.0), 200.0) {
            return Err(GenError::Placement {
                what: "office-floor path".into(),
                message: format!("sample {k} at {eye:?} m has less than 200 mm clearance"),
            });
        }
    }
    Ok(Office {
        layout,
        mesh,
        camera,
        path,
    })
}

impl Office {
    /// The number of emitting triangles.
    pub fn emitting_triangles(&self) -> usize {
        self.mesh
            .tris
            .iter()
            .filter(|(m, _)| self.mesh.materials[*m].ke.iter().any(|&k| k > 0.0))
            .count()
    }

    /// The OBJ text.
    pub fn obj(&self) -> String {
        let p = &self.layout.p;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# office-floor: generated by lls-scenegen (crates/lls-scenes), seed {}.",
            p.seed
        );
        let _ = writeln!(
            s,
            "# {} x {} rooms, {} vertices, {} triangles, {} lights. Metres, Y up.",
            p.nx,
            p.nz,
            self.mesh.positions.len(),
            self.mesh.tris.len(),
            self.layout.lights.len()
        );
        s.push_str("mtllib office-floor.mtl\no office-floor\n");
        s.push_str(&self.mesh.obj_body(0));
        s
    }

    /// The MTL text.
    pub fn mtl(&self) -> String {
        let mut s = String::from(
            "# office-floor materials (diffuse only): generated by lls-scenegen.\n\
             # Lights: the bottom faces of the fixtures (nonzero Ke, facing down).\n\n",
        );
        s.push_str(&self.mesh.mtl());
        s
    }

    /// The SOURCE.md text.
    pub fn source_md(&self) -> String {
        let p = &self.layout.p;
        let doors = self
            .layout
            .doors_x
            .iter()
            .chain(&self.layout.doors_z)
            .flatten()
            .count();
        format!(
            "# office-floor\n\n\
             The project's own scene, generated (not hand-edited) by\n\n\
             ```\ncargo run -p lls-scenes --release -- office-floor --out scenes/office-floor\n```\n\n\
             from `crates/lls-scenes` (`office::generate` with the default `OfficeParams`). The output is\n\
             deterministic: the same command writes the same bytes. It is the analogue of the sketch's\n\
             high-occlusion scene: many rooms, each lit by its own small area light, seen mostly through doorways.\n\n\
             - Layout: {nx} x {nz} rooms on a {room} m pitch, {height} m high, walls {wall} m thick (slabs whose two\n\
             \x20 faces face into the two rooms), floor and ceiling slabs {slab} m, seed {seed}.\n\
             - Doors: {doors} openings {dw} m x {dh} m, centres up to {dj} m off the middle of their wall: a random\n\
             \x20 spanning tree of the room grid (every room reachable) plus {extra:.0}% of the other walls\n\
             \x20 (counter-based hash of the seed).\n\
             - Furniture: desks and square tables (wooden tops on four metal legs) and cabinets (closed boxes),\n\
             \x20 {items} boxes, all facing outwards and kept clear of the lines from each room's centre to its doors.\n\
             - Lights: one {ls} m x {ls} m x 0.05 m fixture box per room, {lights} in all, at the room\n\
             \x20 centre hanging 20-70 mm below the ceiling; its bottom face (normal -y) emits Ke about\n\
             \x20 ({ke}, {ke}, {ke}), varied a little in colour and strength per room (material\n\
             \x20 `light_<i>_<j>`); the other fixture faces are diffuse.\n\
             - Materials: walls Kd 0.7, ceiling 0.75, floor (0.45, 0.40, 0.35), wood, metal and three cabinet\n\
             \x20 colours 0.3-0.55, fixtures 0.8.\n\
             - Mesh: {verts} vertices, {tris} triangles ({emit} emitting). All faces are counter-clockwise from\n\
             \x20 their visible side: walls, floors and ceilings face into the rooms and door passages, an outer\n\
             \x20 skin faces out, furniture and fixtures face out. Vertices are shared at every edge: the mesh is\n\
             \x20 closed (each directed edge has exactly one opposite partner).\n\
             - `camera.json`: eye height 1.6 m, the view through doorways that crosses the most rooms\n\
             \x20 (searched over the layout), vertical fov 60 deg, 320x240.\n\
             - `path.json`: {frames} frames walking through {keys} keyframes (room centres and door centres)\n\
             \x20 at eye height 1.6 m; every point of the renderer's Catmull-Rom curve keeps 0.2 m clear of walls\n\
             \x20 and furniture (checked by the generator).\n",
            nx = p.nx,
            nz = p.nz,
            room = metres(p.room),
            height = metres(p.height),
            wall = metres(p.wall),
            slab = metres(p.slab),
            seed = p.seed,
            dw = metres(p.door_width),
            dh = metres(p.door_height),
            dj = metres(p.door_jitter),
            extra = p.extra_doors * 100.0,
            items = self.layout.items.len(),
            ls = metres(p.light_size),
            lights = self.layout.lights.len(),
            ke = p.light_ke,
            verts = self.mesh.positions.len(),
            tris = self.mesh.tris.len(),
            emit = self.emitting_triangles(),
            frames = self.path.frames,
            keys = self.path.keys.len(),
        )
    }

    /// The files of the scene folder: name and contents.
    pub fn files(&self) -> Vec<(&'static str, String)> {
        vec![
            ("office-floor.obj", self.obj()),
            ("office-floor.mtl", self.mtl()),
            ("camera.json", view::camera_json(&self.camera, 320, 240)),
            ("path.json", self.path.json()),
            ("SOURCE.md", self.source_md()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn office() -> Office {
        generate(&OfficeParams::default()).unwrap()
    }

    fn centroid(m: &Mesh, k: usize) -> [f64; 3] {
        let t = m.tris[k].1;
        std::array::from_fn(|i| {
            t.iter()
                .map(|&v| m.positions[v as usize][i] as f64)
                .sum::<f64>()
                / 3.0
        })
    }

    fn unit(n: P) -> [f64; 3] {
        let l = (n.iter().map(|&c| (c as f64).powi(2)).sum::<f64>()).sqrt();
        n.map(|c| c as f64 / l)
    }

    #[test]
    fn output_is_deterministic() {
        let a = office().files();
        let b = office().files();
        assert_eq!(a, b);
        // A different seed gives a different floor.
        let other = generate(&OfficeParams {
            seed: 6,
            ..OfficeParams::default()
        })
        .unwrap();
        assert_ne!(a[0].1, other.obj());
    }

    #[test]
    fn committed_scene_folder_is_the_generator_output() {
        // scenes/office-floor is generated; it must not drift from the code.
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/office-floor");
        for (name, text) in office().files() {
            let committed = std::fs::read_to_string(dir.join(name)).unwrap();
            assert!(
                committed == text,
                "scenes/office-floor/{name} is stale: rerun the generator"
            );
        }
    }

    #[test]
    fn obj_indices_are_in_range_and_counts_match() {
        let o = office();
        let obj = o.obj();
        let nv = obj.lines().filter(|l| l.starts_with("v ")).count();
        assert_eq!(nv, o.mesh.positions.len());
        let mut nf = 0;
        for l in obj.lines().filter(|l| l.starts_with("f ")) {
            let idx: Vec<usize> = l[2..].split(' ').map(|t| t.parse().unwrap()).collect();
            assert_eq!(idx.len(), 3, "{l}");
            assert!(idx.iter().all(|&i| i >= 1 && i <= nv), "{l}");
            nf += 1;
        }
        assert_eq!(nf, o.mesh.tris.len());
        assert!((5_000..=50_000).contains(&nf), "{nf} triangles");
        // Every usemtl names a material of the MTL.
        let mtl = o.mtl();
        for l in obj.lines().filter(|l| l.starts_with("usemtl ")) {
            assert!(mtl.contains(&format!("newmtl {}\n", &l[7..])), "{l}");
        }
    }

    #[test]
    fn mesh_is_closed_and_has_no_degenerate_triangles() {
        let o = office();
        assert_eq!(o.mesh.open_edges(), vec![]);
        for k in 0..o.mesh.tris.len() {
            assert_ne!(o.mesh.normal(k), [0, 0, 0], "triangle {k} is degenerate");
        }
    }

    #[test]
    fn structure_faces_face_into_the_rooms() {
        let o = office();
        let m = &o.mesh;
        let mut checked = 0;
        for k in 0..m.tris.len() {
            let mat = m.tris[k].0;
            if ![WALL, FLOOR, CEILING, EXTERIOR].contains(&mat) {
                continue;
            }
            let c = centroid(m, k);
            let n = unit(m.normal(k));
            let front = o
                .layout
                .classify_structure(std::array::from_fn(|i| c[i] + 20.0 * n[i]));
            let back = o
                .layout
                .classify_structure(std::array::from_fn(|i| c[i] - 20.0 * n[i]));
            assert_eq!(
                back,
                Place::Solid,
                "triangle {k} ({mat}) at {c:?}: behind is {back:?}"
            );
            if mat == EXTERIOR {
                assert_eq!(front, Place::Outside, "triangle {k} at {c:?}");
            } else {
                assert!(
                    front.is_free(),
                    "triangle {k} ({mat}) at {c:?}: in front is {front:?}"
                );
            }
            checked += 1;
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn every_room_has_exactly_one_light_facing_down() {
        let o = office();
        let m = &o.mesh;
        let rooms = o.layout.rooms();
        assert_eq!(o.layout.lights.len(), rooms);
        let mut per_room = vec![0usize; rooms];
        let mut emitting_materials = std::collections::BTreeSet::new();
        for k in 0..m.tris.len() {
            let mat = m.tris[k].0;
            if !m.materials[mat].ke.iter().any(|&e| e > 0.0) {
                continue;
            }
            emitting_materials.insert(mat);
            let n = m.normal(k);
            assert!(
                n[0] == 0 && n[2] == 0 && n[1] < 0,
                "emitter {k} normal {n:?}"
            );
            let c = centroid(m, k);
            match o.layout.classify_structure([c[0], c[1] - 100.0, c[2]]) {
                Place::Room(r) => {
                    assert_eq!(mat, FIRST_LIGHT + r);
                    per_room[r] += 1;
                }
                other => panic!("emitter {k} above {other:?}"),
            }
            // Just below the ceiling.
            assert!(c[1] < o.layout.p.height as f64 && c[1] > o.layout.p.height as f64 - 200.0);
        }
        // One quad (two triangles) per room, one emitting material per light.
        assert!(per_room.iter().all(|&n| n == 2), "{per_room:?}");
        assert_eq!(emitting_materials.len(), rooms);
        assert_eq!(o.emitting_triangles(), 2 * rooms);
    }

    #[test]
    fn every_room_is_reachable_and_doors_join_neighbours() {
        let l = office().layout;
        let mut seen = vec![false; l.rooms()];
        let mut stack = vec![0];
        seen[0] = true;
        while let Some(r) = stack.pop() {
            for (nb, _) in l.exits(r) {
                assert!(
                    l.exits(nb).iter().any(|&(b, _)| b == r),
                    "door {r}-{nb} is one-way"
                );
                if !seen[nb] {
                    seen[nb] = true;
                    stack.push(nb);
                }
            }
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn furniture_stands_in_its_room_clear_of_walls_and_doors() {
        let l = office().layout;
        assert!(l.items.len() > 5 * l.rooms(), "{} boxes", l.items.len());
        for it in &l.items {
            for x in [it.min[0], it.max[0]] {
                for y in [it.min[1], it.max[1]] {
                    for z in [it.min[2], it.max[2]] {
                        let place = l.classify_structure([x as f64, (y as f64).max(1.0), z as f64]);
                        assert_eq!(place, Place::Room(it.room), "{it:?}");
                    }
                }
            }
            let (cx, cz) = l.centre(it.room);
            for (_, (dx, dz)) in l.exits(it.room) {
                let d = segment_rect_dist(
                    [cx as f64, cz as f64],
                    [dx as f64, dz as f64],
                    [it.min[0] as f64, it.min[2] as f64],
                    [it.max[0] as f64, it.max[2] as f64],
                );
                assert!(d >= 600.0, "{it:?} blocks a door ({d} mm)");
            }
        }
    }

    #[test]
    fn camera_and_path_stay_inside_the_floor_and_out_of_walls() {
        let o = office();
        let l = &o.layout;
        let (w, d) = (
            (l.p.nx as i64 * l.p.room) as f64,
            (l.p.nz as i64 * l.p.room) as f64,
        );
        let inside = |e: [f64; 3]| {
            let q = e.map(|c| c * 1000.0);
            q[0] > 0.0 && q[0] < w && q[2] > 0.0 && q[2] < d && l.clear(q, 200.0)
        };
        assert!(inside(o.camera.eye), "{:?}", o.camera);
        assert_eq!(o.camera.eye[1], 1.6);
        // The camera sees through at least two doorways.
        let e = o.camera.eye.map(|c| c * 1000.0);
        let t = o.camera.target.map(|c| c * 1000.0);
        let len = ((t[0] - e[0]).powi(2) + (t[2] - e[2]).powi(2)).sqrt();
        let (rooms, _) = l.sight(e, [(t[0] - e[0]) / len, (t[2] - e[2]) / len]);
        assert!(rooms >= 3, "camera sees {rooms} rooms");
        assert!(o.path.keys.len() >= 5, "{} keyframes", o.path.keys.len());
        for k in &o.path.keys {
            assert_eq!(k.eye[1], 1.6);
            assert!(inside(k.eye), "{k:?}");
        }
        let mut doors = 0;
        let mut was_door = false;
        for (eye, target) in o.path.samples(5000) {
            assert!(inside(eye), "{eye:?}");
            let v: f64 = (0..3)
                .map(|i| (target[i] - eye[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(v > 1.0, "target {target:?} too near the eye {eye:?}");
            let is_door = l.classify(eye.map(|c| c * 1000.0)) == Place::Door;
            doors += (is_door && !was_door) as usize;
            was_door = is_door;
        }
        assert_eq!(doors, (o.path.keys.len() - 1) / 2, "doorways passed");
    }

    #[test]
    fn classify_matches_a_brute_force_of_the_slabs() {
        // Brute force: a point is solid when inside some wall slab and not in
        // a door opening of that slab.
        let l = office().layout;
        let p = &l.p;
        let h = (p.wall / 2) as f64;
        for k in 0..20_000u64 {
            let q = [
                uniform(9, 0, k) * (p.nx as i64 * p.room) as f64,
                1.0 + uniform(9, 1, k) * (p.height - 2) as f64,
                uniform(9, 2, k) * (p.nz as i64 * p.room) as f64,
            ];
            let mut solid = false;
            let mut door = false;
            for line in 0..=p.nx {
                let x = (line as i64 * p.room) as f64;
                if (q[0] - x).abs() < h {
                    let j = (q[2] / p.room as f64) as usize;
                    let open = l.door_x(line, j).is_some_and(|d| {
                        q[2] > d.lo as f64 && q[2] < d.hi as f64 && q[1] < p.door_height as f64
                    });
                    let corner =
                        (0..=p.nz).any(|lz| (q[2] - (lz as i64 * p.room) as f64).abs() < h);
                    if open && !corner {
                        door = true
                    } else {
                        solid = true
                    }
                }
            }
            for line in 0..=p.nz {
                let z = (line as i64 * p.room) as f64;
                if (q[2] - z).abs() < h {
                    let i = (q[0] / p.room as f64) as usize;
                    let open = l.door_z(i, line).is_some_and(|d| {
                        q[0] > d.lo as f64 && q[0] < d.hi as f64 && q[1] < p.door_height as f64
                    });
                    let corner =
                        (0..=p.nx).any(|lx| (q[0] - (lx as i64 * p.room) as f64).abs() < h);
                    if open && !corner {
                        door = true
                    } else {
                        solid = true
                    }
                }
            }
            let got = l.classify_structure(q);
            let want = if solid {
                Place::Solid
            } else if door {
                Place::Door
            } else {
                got
            };
            assert_eq!(got, want, "{q:?}");
            if !solid && !door {
                assert!(matches!(got, Place::Room(_)), "{q:?}");
            }
        }
    }

    #[test]
    fn bad_parameters_are_errors_not_panics() {
        for p in [
            OfficeParams {
                nx: 0,
                ..Default::default()
            },
            OfficeParams {
                room: 2000,
                ..Default::default()
            },
            OfficeParams {
                door_height: 2900,
                ..Default::default()
            },
            OfficeParams {
                light_ke: f64::NAN,
                ..Default::default()
            },
            OfficeParams {
                wall: 151,
                ..Default::default()
            },
        ] {
            let e = generate(&p).unwrap_err();
            assert!(matches!(e, GenError::Param { .. }), "{e}");
        }
        // A single room has no doors but is still a valid scene.
        let one = generate(&OfficeParams {
            nx: 1,
            nz: 1,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(one.layout.lights.len(), 1);
        assert!(one.mesh.open_edges().is_empty());
    }
}
