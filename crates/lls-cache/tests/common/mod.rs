//! Shared helpers of the integration tests: synthetic caches, the
//! project's counter-based random source, scratch directories, and an
//! independent re-implementation of the documented header layout (from
//! `cache-format.md`, not from the crate) used to "re-seal" mutated files.
#![allow(
    dead_code,
    reason = "each test binary uses a different subset of the helpers"
)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use lls_cache::{Baked, BakedFrame, Cache, CacheError, CacheMeta, write_cache};
use lls_core::cells::CellRule;
use lls_core::records::{
    BVH_EMPTY, BvhNode, CellEmitter, CellFar, CellInfo, CutAggregate, CutEntry, Emitter, KdNode,
    LightNode, Material, PackedPartial, PartialEntry, Ssp, TriPack, Triangle, VPL_ON_LIGHT,
    VPL_ON_REFLECTOR, Vpl, WIDE_BLOCK, pack_partials, partial_block_count,
};

/// A 64-bit hash of `z` (SplitMix64: the project's mixer over `z` plus the
/// golden-ratio increment).
pub fn mix(z: u64) -> u64 {
    lls_core::sampling::mix64(z.wrapping_add(0x9E37_79B9_7F4A_7C15))
}

/// Counter-based random numbers: the project's generator
/// ([`lls_core::sampling::Rng`]) for `(seed, stream)`, with bounded draws.
#[derive(Clone, Debug)]
pub struct Rng(lls_core::sampling::Rng);

impl Rng {
    pub fn new(seed: u64, stream: u64) -> Rng {
        Rng(lls_core::sampling::Rng::new(seed, stream, 0))
    }
    pub fn next(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next()) * u128::from(n)) >> 64) as u64
    }
    pub fn f32(&mut self) -> f32 {
        self.0.next_f32()
    }
    pub fn v3(&mut self) -> [f32; 3] {
        [self.f32(), self.f32(), self.f32()]
    }
}

/// Owned arrays of a synthetic, internally consistent cache.
#[derive(Clone, Debug, PartialEq)]
pub struct Owned {
    pub meta: CacheMeta,
    pub frame: BakedFrame,
    pub triangles: Vec<Triangle>,
    pub tri_material: Vec<u32>,
    pub materials: Vec<Material>,
    pub bvh_nodes: Vec<BvhNode>,
    pub bvh_tris: Vec<TriPack>,
    pub emitters: Vec<Emitter>,
    pub vpls: Vec<Vpl>,
    pub cut_aggregates: Vec<CutAggregate>,
    pub ssps: Vec<Ssp>,
    pub kd_nodes: Vec<KdNode>,
    pub cells: Vec<CellInfo>,
    pub cell_cuts: Vec<CutEntry>,
    pub cell_partials: Vec<PackedPartial>,
    pub partial_bases: Vec<u32>,
    pub partial_wide: Vec<u32>,
    pub cell_emitters: Vec<CellEmitter>,
    pub cell_far: Vec<CellFar>,
    pub partial_blocks: Vec<u32>,
    pub partial_within: Vec<u8>,
    pub cell_seen: Vec<f64>,
    pub emitter_groups: Vec<u32>,
}

impl Owned {
    pub fn baked(&self) -> Baked<'_> {
        Baked {
            triangles: &self.triangles,
            tri_material: &self.tri_material,
            materials: &self.materials,
            bvh_nodes: &self.bvh_nodes,
            bvh_tris: &self.bvh_tris,
            emitters: &self.emitters,
            vpls: &self.vpls,
            cut_aggregates: &self.cut_aggregates,
            ssps: &self.ssps,
            kd_nodes: &self.kd_nodes,
            cells: &self.cells,
            cell_cuts: &self.cell_cuts,
            cell_partials: &self.cell_partials,
            cell_emitters: &self.cell_emitters,
            cell_far: &self.cell_far,
            partial_blocks: &self.partial_blocks,
            partial_within: &self.partial_within,
            cell_seen: &self.cell_seen,
            emitter_groups: &self.emitter_groups,
            partial_bases: &self.partial_bases,
            partial_wide: &self.partial_wide,
            frame: self.frame,
        }
    }

    /// Writes the cache to `path` with [`write_cache`].
    pub fn write(&self, path: &std::path::Path) -> Result<u64, CacheError> {
        write_cache(path, &self.meta, &self.baked())
    }
}

/// A small synthetic cache; sizes vary with `seed` (`n_vpls` may be 0).
pub fn synthetic(seed: u64) -> Owned {
    let mut r = Rng::new(seed, 1);
    let n_tri = 1 + r.below(40) as usize;
    let n_mat = 1 + r.below(5) as usize;
    let n_vpl = if seed % 5 == 4 {
        0
    } else {
        1 + r.below(60) as usize
    };
    let n_ssp = 1 + r.below(20) as usize;
    let triangles: Vec<Triangle> = (0..n_tri)
        .map(|_| Triangle {
            v: [r.v3(), r.v3(), r.v3()],
        })
        .collect();
    let tri_material = (0..n_tri).map(|_| r.below(n_mat as u64) as u32).collect();
    let materials = (0..n_mat)
        .map(|_| Material {
            kd: r.v3(),
            ke: r.v3(),
        })
        .collect();
    let bvh_nodes = (0..1 + n_tri / 8)
        .map(|i| BvhNode {
            bounds: [[r.f32(); 8]; 6],
            child: [
                i as u32 + 1,
                r.below(1 << 31) as u32,
                BVH_EMPTY,
                0,
                0,
                0,
                0,
                0,
            ],
            reserved: [0; 8],
        })
        .collect();
    // Triangle indices in range (or empty lanes), arbitrary vertices: the
    // cache checks the indices, the tracer the rest.
    let bvh_tris = (0..n_tri.div_ceil(4))
        .map(|i| TriPack {
            v: [[[r.f32(); 4]; 3]; 3],
            tri: std::array::from_fn(|lane| {
                let t = 4 * i + lane;
                if t < n_tri {
                    (n_tri - 1 - t) as u32
                } else {
                    BVH_EMPTY
                }
            }),
        })
        .collect();
    let n_em = 1 + r.below(3) as usize;
    let emitters: Vec<Emitter> = (0..n_em)
        .map(|i| Emitter {
            triangle: r.below(n_tri as u64) as u32,
            area: r.f32(),
            power: r.f32(),
            cdf: (i + 1) as f32 / n_em as f32,
        })
        .collect();
    // Groups of two consecutive emitters (the last one maybe alone).
    let emitter_groups: Vec<u32> = (0..n_em as u32).step_by(2).collect();
    let vpls = (0..n_vpl)
        .map(|i| Vpl {
            pos: r.v3(),
            pos_err: r.v3(),
            normal: r.v3(),
            flux: r.v3(),
            // The VPLs on lights first, as the bake stores them.
            kind: if i < n_vpl / 3 {
                VPL_ON_LIGHT
            } else {
                VPL_ON_REFLECTOR
            },
            triangle: r.below(n_tri as u64) as u32,
        })
        .collect();
    let ssps = (0..n_ssp)
        .map(|i| Ssp {
            pos: r.v3(),
            normal: r.v3(),
            triangle: r.below(n_tri as u64) as u32,
            cell: i as u32,
        })
        .collect();
    let kd_nodes = (0..n_ssp)
        .map(|i| KdNode {
            ssp: r.below(n_ssp as u64) as u32,
            axis: if 2 * i + 1 < n_ssp { (i % 3) as u32 } else { 3 },
        })
        .collect();
    // A cut's aggregate nodes (the leaves are the VPLs): one over all of
    // them.
    let cut_aggregates: Vec<CutAggregate> = if n_vpl > 1 {
        vec![CutAggregate::new(&LightNode {
            pos: r.v3(),
            radius: r.f32(),
            flux_normal: [r.v3(), r.v3(), r.v3()],
            power: r.f32(),
            first: 0,
            count: n_vpl as u32,
        })]
    } else {
        Vec::new()
    };
    let n_nodes = n_vpl + cut_aggregates.len();
    let mut cells = Vec::new();
    let mut cell_cuts = Vec::new();
    let mut cell_partials = Vec::new();
    let mut partial_bases = Vec::new();
    let mut partial_wide = Vec::new();
    let mut cell_emitters = Vec::new();
    let mut partial_blocks = Vec::new();
    for _ in 0..n_ssp {
        // Up to three blocks of partly visible entries.
        let (n_cut, n_partial) = if n_vpl == 0 {
            (0, 0)
        } else {
            (r.below(6) as u32, r.below(40) as u32)
        };
        cells.push(CellInfo {
            cut_first: cell_cuts.len() as u32,
            n_cut,
            partial_first: cell_partials.len() as u32,
            n_partial,
            n_samples: r.below(64) as u32,
            full_total: r.f32(),
            radius: r.f32(),
            clamp: r.f32(),
            light_clamp: r.f32(),
            partial_cv: r.v3(),
            emitter_first: cell_emitters.len() as u32,
            n_emitters: 1,
            cut_scale: r.f32(),
            block_first: partial_blocks.len() as u32,
        });
        let n_blocks = partial_block_count(n_partial);
        partial_blocks.extend(
            (1..=n_blocks)
                .map(|b| (u64::from(u32::MAX) * u64::from(b) / u64::from(n_blocks)) as u32),
        );
        cell_emitters.push(CellEmitter {
            group: r.below(emitter_groups.len() as u64) as u32,
            whole: r.below(2) as u32,
            cdf: 1.0,
        });
        for _ in 0..n_cut {
            cell_cuts.push(CutEntry {
                node: r.below(n_nodes as u64) as u32,
                cdf: r.f32(),
            });
        }
        let entries: Vec<PartialEntry> = (0..n_partial)
            .map(|_| PartialEntry::new(r.below(n_vpl as u64) as u32, r.f32(), r.f32()))
            .collect();
        if r.below(4) == 0 {
            // Stored as wide blocks (whole indices), which a reader must
            // take whatever the blocks' spans.
            for block in entries.chunks(lls_core::records::PARTIAL_BLOCK) {
                partial_bases.push(WIDE_BLOCK | partial_wide.len() as u32);
                partial_wide.extend(block.iter().map(|e| e.vpl));
                cell_partials.extend(block.iter().map(|e| PackedPartial {
                    vpl_low: 0,
                    visible_q: e.visible_q,
                    geometry_q: e.geometry_q,
                }));
            }
        } else {
            pack_partials(
                &entries,
                &mut cell_partials,
                &mut partial_bases,
                &mut partial_wide,
            );
        }
    }
    let partial_within = (0..cell_partials.len())
        .map(|_| 1 + r.below(255) as u8)
        .collect();
    let mut stats = BTreeMap::new();
    stats.insert("bake_seconds".to_string(), 1.25);
    stats.insert("vpls".to_string(), n_vpl as f64);
    stats.insert("mean_full".to_string(), r.f32() as f64);
    let cell_far = cells
        .iter()
        .map(|c| CellFar {
            n_near: c.n_cut,
            ..CellFar::default()
        })
        .collect();
    Owned {
        meta: CacheMeta {
            producer: "lls 0.1.0".into(),
            scene_name: "cornell.obj".into(),
            scene_hash: mix(seed ^ 0xC0FFEE),
            seed,
            light_paths: 1000 + seed,
            max_bounces: 3,
            cells: n_ssp as u32,
            cell_samples: 16,
            cut_error: 0.02,
            stats,
        },
        frame: BakedFrame {
            rule: CellRule {
                normal_cos: 0.9,
                plane_slope: 0.25,
                max_dist: 0.75,
            },
            cell_reach: 1.5,
            scene_center: [0.5, 1.0, -0.25],
            scene_radius: 2.0,
            fallback_clamp: 0.1,
            fallback_light_clamp: 0.05,
            direct_from_emitters: true,
        },
        triangles,
        tri_material,
        materials,
        bvh_nodes,
        bvh_tris,
        emitters,
        vpls,
        cut_aggregates,
        ssps,
        kd_nodes,
        cells,
        cell_cuts,
        cell_partials,
        partial_bases,
        partial_wide,
        cell_emitters,
        cell_far,
        partial_within,
        cell_seen: (0..n_ssp).map(|i| (i * 7 % 50) as f64 + 0.25).collect(),
        partial_blocks,
        emitter_groups,
    }
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lls-cache-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

// ---- Independent reading of the documented layout (cache-format.md). ----

pub const HEADER: usize = 64;
pub const ENTRY: usize = 64;

pub fn rd_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}
pub fn rd_u64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}
pub fn wr_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
pub fn wr_u64(b: &mut [u8], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

/// One table entry as documented.
#[derive(Clone, Debug)]
pub struct Entry {
    pub name: String,
    pub offset: u64,
    pub length: u64,
    pub count: u64,
    pub elem: u32,
}

/// The section count at header offset 24.
pub fn section_count(b: &[u8]) -> usize {
    rd_u32(b, 24) as usize
}

/// The documented table of a well-formed file.
pub fn entries(b: &[u8]) -> Vec<Entry> {
    (0..section_count(b))
        .map(|i| {
            let e = &b[HEADER + i * ENTRY..HEADER + (i + 1) * ENTRY];
            let len = e[..16].iter().position(|&c| c == 0).unwrap_or(16);
            Entry {
                name: String::from_utf8_lossy(&e[..len]).into_owned(),
                offset: rd_u64(e, 16),
                length: rd_u64(e, 24),
                count: rd_u64(e, 32),
                elem: rd_u32(e, 40),
            }
        })
        .collect()
}

/// Recomputes the header checksum (xxh3-64 of bytes 0..56, then the table).
pub fn reseal_header(b: &mut [u8]) {
    if b.len() < HEADER {
        return;
    }
    let n = (rd_u32(b, 24) as usize).min(256);
    let end = (HEADER + n * ENTRY).min(b.len());
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    h.update(&b[..56]);
    h.update(&b[HEADER..end]);
    let sum = h.digest();
    wr_u64(b, 56, sum);
}

/// Recomputes every in-bounds section checksum, then the header checksum.
pub fn reseal_all(b: &mut [u8]) {
    if b.len() < HEADER {
        return;
    }
    let n = (rd_u32(b, 24) as usize).min(256);
    for i in 0..n {
        let e = HEADER + i * ENTRY;
        if e + ENTRY > b.len() {
            break;
        }
        let off = rd_u64(b, e + 16);
        let len = rd_u64(b, e + 24);
        if let Some(end) = off.checked_add(len)
            && end <= b.len() as u64
        {
            let sum = xxhash_rust::xxh3::xxh3_64(&b[off as usize..end as usize]);
            wr_u64(b, e + 48, sum);
        }
    }
    reseal_header(b);
}

/// Index of the entry named `name`.
pub fn entry_index(b: &[u8], name: &str) -> usize {
    entries(b).iter().position(|e| e.name == name).unwrap()
}

/// Byte offset of entry `i`'s field at `field` (16 offset, 24 length, 32 count, 40 elem size).
pub fn entry_field(i: usize, field: usize) -> usize {
    HEADER + i * ENTRY + field
}

/// Follows every stored index the way render would.
pub fn touch_everything(cache: &Cache) -> u64 {
    let c = cache.baked();
    let mut acc = 0u64;
    for &m in c.tri_material {
        acc += c.materials[m as usize].kd[0].to_bits() as u64;
    }
    for p in c.bvh_tris {
        for &t in &p.tri {
            if t != BVH_EMPTY {
                acc += c.triangles[t as usize].v[0][0].to_bits() as u64;
            }
        }
    }
    for e in c.emitters {
        acc += c.triangles[e.triangle as usize].v[1][1].to_bits() as u64;
    }
    for v in c.vpls {
        acc += c.triangles[v.triangle as usize].v[2][2].to_bits() as u64;
    }
    for s in c.ssps {
        acc += c.triangles[s.triangle as usize].v[0][1].to_bits() as u64;
        acc += c.cells[s.cell as usize].n_cut as u64;
    }
    for k in c.kd_nodes {
        acc += c.ssps[k.ssp as usize].cell as u64 + k.axis as u64;
    }
    for cell in c.cells {
        let (first, n) = (cell.cut_first as usize, cell.n_cut as usize);
        for e in &c.cell_cuts[first..first + n] {
            let node = lls_core::light::light_node(e.node, c.vpls, c.cut_aggregates).unwrap();
            for v in &c.vpls[node.first as usize..(node.first + node.count) as usize] {
                acc += v.kind as u64;
            }
        }
        for e in c.partials_of(cell).iter() {
            acc += c.vpls[e.vpl as usize].kind as u64;
        }
    }
    acc + c.bvh_nodes.len() as u64 + cache.sections().len() as u64 + cache.describe().len() as u64
}
