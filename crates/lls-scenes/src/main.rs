//! `lls-scenegen`: writes the generated scenes.
//!
//! ```text
//! lls-scenegen office-floor --out scenes/office-floor [--seed 5 --nx 10 --nz 10 --light-ke 10]
//! lls-scenegen sibenik-lights --input ../shared/scenes/sibenik/sibenik.obj \
//!     --out out/sibenik-lights --meta scenes/sibenik-lights
//! lls-scenegen sponza-lights --input ../shared/scenes/sponza-dabrovic/sponza.obj \
//!     --out out/sponza-lights --meta scenes/sponza-lights
//! ```
#![forbid(unsafe_code)]

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use lls_scenes::source::Report;
use lls_scenes::{office, sibenik, sponza, write_file};

#[derive(Parser)]
#[command(
    name = "lls-scenegen",
    about = "Generate the lls test scenes (deterministic OBJ/MTL + camera/path JSON)"
)]
struct Cli {
    #[command(subcommand)]
    scene: Scene,
}

#[derive(Subcommand)]
enum Scene {
    /// A floor of rooms joined by doorways, one area light per room.
    OfficeFloor {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Layout seed.
        #[arg(long, default_value_t = 5)]
        seed: u64,
        /// Rooms along x.
        #[arg(long, default_value_t = 10)]
        nx: usize,
        /// Rooms along z.
        #[arg(long, default_value_t = 10)]
        nz: usize,
        /// Mean emitted radiance of the lights.
        #[arg(long, default_value_t = 10.0)]
        light_ke: f64,
    },
    /// The Sibenik cathedral with light fixtures added in the nave.
    SibenikLights {
        /// The original sibenik.obj (its MTL and textures are read beside it).
        #[arg(long)]
        input: PathBuf,
        /// Folder for the combined OBJ, MTL and textures.
        #[arg(long, default_value = "out/sibenik-lights")]
        out: PathBuf,
        /// Folder for SOURCE.md, camera.json and path.json.
        #[arg(long, default_value = "scenes/sibenik-lights")]
        meta: PathBuf,
    },
    /// The Sponza atrium with a stone material and light fixtures under
    /// its arcades.
    SponzaLights {
        /// The original sponza.obj (geometry only).
        #[arg(long)]
        input: PathBuf,
        /// Folder for the combined OBJ and MTL.
        #[arg(long, default_value = "out/sponza-lights")]
        out: PathBuf,
        /// Folder for SOURCE.md, camera.json and path.json.
        #[arg(long, default_value = "scenes/sponza-lights")]
        meta: PathBuf,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().scene {
        Scene::OfficeFloor {
            out,
            seed,
            nx,
            nz,
            light_ke,
        } => {
            let params = office::OfficeParams {
                seed,
                nx,
                nz,
                light_ke,
                ..Default::default()
            };
            let o = office::generate(&params).context("office-floor")?;
            for (name, text) in o.files() {
                write_file(&out, name, text.as_bytes())?;
                println!("wrote {} ({} bytes)", out.join(name).display(), text.len());
            }
            println!(
                "office-floor: {} rooms, {} vertices, {} triangles, {} lights ({} emitting triangles), {} furniture boxes, {} path keyframes",
                o.layout.rooms(),
                o.mesh.positions.len(),
                o.mesh.tris.len(),
                o.layout.lights.len(),
                o.emitting_triangles(),
                o.layout.items.len(),
                o.path.keys.len()
            );
        }
        Scene::SibenikLights { input, out, meta } => {
            let r = sibenik::generate(&input, &out, &meta, &sibenik::SibenikParams::default())
                .context("sibenik-lights")?;
            print_report("sibenik-lights", &r);
        }
        Scene::SponzaLights { input, out, meta } => {
            let r = sponza::generate(&input, &out, &meta, &sponza::SponzaParams::default())
                .context("sponza-lights")?;
            print_report("sponza-lights", &r);
        }
    }
    Ok(())
}

/// Prints what an edit of a public scene wrote.
fn print_report(scene: &str, r: &Report) {
    for (path, size) in &r.files {
        println!("wrote {} ({size} bytes)", path.display());
    }
    println!(
        "{scene}: {} original triangles + {} added ({} fixtures, {} emitting triangles)",
        r.original_tris, r.added_tris, r.fixtures, r.emitting_tris
    );
}
