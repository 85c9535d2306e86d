//! Linear RGB images: EXR input and output, PNG previews, error metrics.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A linear RGB float image, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` pixels, row by row from the top.
    pub pixels: Vec<[f32; 3]>,
}

/// Why an image could not be read, written or compared.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// A file operation failed.
    #[error("{path}: {op}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The cause.
        message: String,
    },
    /// The EXR encoder or decoder failed.
    #[error("{path}: EXR error: {message}")]
    Exr {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// The PNG encoder failed.
    #[error("{path}: PNG error: {message}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// The image has no pixels, or its pixel count does not match its size.
    #[error("{what}: invalid image size {width}x{height} with {pixels} pixels")]
    BadSize {
        /// Which image.
        what: String,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Number of pixels stored.
        pixels: usize,
    },
    /// The two images of a comparison differ in size.
    #[error("image is {width}x{height} but the reference is {ref_width}x{ref_height}")]
    SizeMismatch {
        /// Width of the image.
        width: u32,
        /// Height of the image.
        height: u32,
        /// Width of the reference.
        ref_width: u32,
        /// Height of the reference.
        ref_height: u32,
    },
    /// A pixel is NaN or infinite.
    #[error("{what}: pixel ({x}, {y}) is not finite: {value:?}")]
    NonFinite {
        /// Which image.
        what: String,
        /// Column.
        x: u32,
        /// Row.
        y: u32,
        /// The pixel.
        value: [f32; 3],
    },
    /// The reference's mean is not positive, so relative metrics are undefined.
    #[error("the reference image's mean {mean} is not positive: relative metrics are undefined")]
    BlackReference {
        /// Mean over all pixels and channels.
        mean: f64,
    },
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A temporary path next to `path` (same directory, so a rename is atomic).
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "image".to_owned());
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = format!(".{name}.tmp-{}-{n}", std::process::id());
    match path.parent() {
        Some(dir) => dir.join(tmp),
        None => PathBuf::from(tmp),
    }
}

fn io_err(path: &Path, op: &'static str, e: impl std::fmt::Display) -> ImageError {
    ImageError::Io {
        path: path.to_owned(),
        op,
        message: e.to_string(),
    }
}

/// Writes through `write` into a temporary file beside `path`, then renames
/// it over `path`; the temporary file is removed on failure.
fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<std::fs::File>) -> Result<(), ImageError>,
) -> Result<(), ImageError> {
    let tmp = temp_path(path);
    let result = (|| {
        let file = std::fs::File::create(&tmp).map_err(|e| io_err(path, "cannot create", e))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w
            .into_inner()
            .map_err(|e| io_err(path, "cannot write", e.error()))?;
        file.sync_all()
            .map_err(|e| io_err(path, "cannot sync", e))?;
        std::fs::rename(&tmp, path).map_err(|e| io_err(path, "cannot rename into place", e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The sRGB opto-electronic transfer function for a value in `[0, 1]`.
fn srgb_oetf(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// An 8-bit sRGB code for a linear value scaled by `scale` (NaN gives 0).
fn to_srgb8(v: f32, scale: f32) -> u8 {
    let x = v * scale;
    let x = if x > 0.0 { x.min(1.0) } else { 0.0 };
    (srgb_oetf(x) * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

impl Image {
    /// A black image.
    pub fn new(width: u32, height: u32) -> Image {
        Image {
            width,
            height,
            pixels: vec![[0.0; 3]; width as usize * height as usize],
        }
    }

    /// The pixel at column `x`, row `y` (row 0 at the top), if in range.
    pub fn get(&self, x: u32, y: u32) -> Option<[f32; 3]> {
        if x < self.width && y < self.height {
            self.pixels
                .get(y as usize * self.width as usize + x as usize)
                .copied()
        } else {
            None
        }
    }

    /// Mean of each channel over all pixels (`f64` sums); zero if empty.
    pub fn mean(&self) -> [f64; 3] {
        if self.pixels.is_empty() {
            return [0.0; 3];
        }
        let mut s = [0.0f64; 3];
        for p in &self.pixels {
            for c in 0..3 {
                s[c] += p[c] as f64;
            }
        }
        let n = self.pixels.len() as f64;
        s.map(|v| v / n)
    }

    fn check_size(&self, what: &str) -> Result<(), ImageError> {
        let n = self.width as usize * self.height as usize;
        if n == 0 || self.pixels.len() != n {
            return Err(ImageError::BadSize {
                what: what.to_owned(),
                width: self.width,
                height: self.height,
                pixels: self.pixels.len(),
            });
        }
        Ok(())
    }

    /// Writes a linear float32 RGB EXR (lossless), through a temporary file
    /// in the same directory renamed into place.
    pub fn write_exr(&self, path: &Path) -> Result<(), ImageError> {
        use exr::prelude::*;
        self.check_size(&path.display().to_string())?;
        let w = self.width as usize;
        let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
            let p = self.pixels[y * w + x];
            (p[0], p[1], p[2])
        });
        // Chunks compress in parallel; `Increasing` line order makes the
        // writer put them in the file in order, so the same pixels always
        // give the same bytes (the default leaves the order to whichever
        // thread finishes first).
        let encoding = Encoding {
            line_order: LineOrder::Increasing,
            ..Encoding::FAST_LOSSLESS
        };
        let layer = Layer::new(
            (w, self.height as usize),
            LayerAttributes::default(),
            encoding,
            channels,
        );
        let image = Image::from_layer(layer);
        write_atomically(path, |out| {
            image
                .write()
                .to_buffered(&mut *out)
                .map_err(|e| ImageError::Exr {
                    path: path.to_owned(),
                    message: e.to_string(),
                })?;
            out.flush().map_err(|e| io_err(path, "cannot write", e))
        })
    }

    /// Reads the first RGB(A) layer of an EXR file (any sample type,
    /// converted to `f32`; alpha is dropped).
    pub fn read_exr(path: &Path) -> Result<Image, ImageError> {
        use exr::prelude::*;
        let exr_err = |e: exr::error::Error| ImageError::Exr {
            path: path.to_owned(),
            message: e.to_string(),
        };
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .rgba_channels(
                |size: Vec2<usize>, _: &RgbaChannels| (size, vec![[0.0f32; 3]; size.area()]),
                |(size, pixels): &mut (Vec2<usize>, Vec<[f32; 3]>),
                 pos: Vec2<usize>,
                 (r, g, b, _a): (f32, f32, f32, f32)| {
                    if let Some(p) = pixels.get_mut(pos.y() * size.width() + pos.x()) {
                        *p = [r, g, b];
                    }
                },
            )
            .first_valid_layer()
            .all_attributes()
            .from_file(path)
            .map_err(exr_err)?;
        let (size, pixels) = image.layer_data.channel_data.pixels;
        let (Ok(width), Ok(height)) = (u32::try_from(size.width()), u32::try_from(size.height()))
        else {
            return Err(ImageError::Exr {
                path: path.to_owned(),
                message: format!("size {}x{} too large", size.width(), size.height()),
            });
        };
        let img = self::Image {
            width,
            height,
            pixels,
        };
        img.check_size(&path.display().to_string())?;
        Ok(img)
    }

    /// Writes an 8-bit sRGB PNG preview: each value times `2^exposure`,
    /// clamped to `[0, 1]` (NaN as 0), through the sRGB transfer curve.
    pub fn write_png(&self, path: &Path, exposure: f32) -> Result<(), ImageError> {
        self.check_size(&path.display().to_string())?;
        let scale = if exposure.is_finite() {
            exposure.exp2()
        } else {
            1.0
        };
        let mut data = Vec::with_capacity(self.pixels.len() * 3);
        for p in &self.pixels {
            for c in p {
                data.push(to_srgb8(*c, scale));
            }
        }
        let png_err = |e: png::EncodingError| ImageError::Png {
            path: path.to_owned(),
            message: e.to_string(),
        };
        write_atomically(path, |out| {
            let mut enc = png::Encoder::new(&mut *out, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
            let mut writer = enc.write_header().map_err(png_err)?;
            writer.write_image_data(&data).map_err(png_err)?;
            writer.finish().map_err(png_err)?;
            out.flush().map_err(|e| io_err(path, "cannot write", e))
        })
    }

    /// True if every channel of every pixel is finite and `>= 0`.
    pub fn is_finite_nonneg(&self) -> bool {
        self.pixels
            .iter()
            .all(|p| p.iter().all(|c| c.is_finite() && *c >= 0.0))
    }

    fn check_finite(&self, what: &str) -> Result<(), ImageError> {
        let w = self.width.max(1) as usize;
        match self
            .pixels
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            None => Ok(()),
            Some(i) => Err(ImageError::NonFinite {
                what: what.to_owned(),
                x: (i % w) as u32,
                y: (i / w) as u32,
                value: self.pixels[i],
            }),
        }
    }
}

/// Error metrics of an image against a reference (all over pixels and
/// channels).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// Root mean squared error.
    pub rmse: f64,
    /// `rmse / mean(reference)`.
    pub rel_rmse: f64,
    /// Mean of `(a - b)^2 / (b^2 + 0.01)`.
    pub relmse: f64,
    /// Mean absolute error.
    pub mae: f64,
    /// `mean(image) / mean(reference)`.
    pub mean_ratio: f64,
}

/// Pixels of `image` darker than half of `reference` (mean of the
/// channels), among those where the reference is above 1 % of its own
/// mean: the black dots a misclassified VPL or a missed light leaves. Both
/// images must have the same size (pixels beyond the shorter are ignored).
pub fn dark_pixels(image: &Image, reference: &Image) -> u64 {
    let lum = |p: &[f32; 3]| (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0;
    let n = reference.pixels.len().max(1) as f64;
    let floor = 0.01 * reference.pixels.iter().map(lum).sum::<f64>() / n;
    image
        .pixels
        .iter()
        .zip(&reference.pixels)
        .filter(|(a, b)| {
            let r = lum(b);
            r > floor && lum(a) < 0.5 * r
        })
        .count() as u64
}

/// Compares `image` with `reference`: see [`Metrics`]. Fails if the sizes
/// differ, either image has a non-finite pixel, or the reference's mean is
/// not positive.
pub fn compare(image: &Image, reference: &Image) -> Result<Metrics, ImageError> {
    if image.width != reference.width || image.height != reference.height {
        return Err(ImageError::SizeMismatch {
            width: image.width,
            height: image.height,
            ref_width: reference.width,
            ref_height: reference.height,
        });
    }
    image.check_size("image")?;
    reference.check_size("reference")?;
    image.check_finite("image")?;
    reference.check_finite("reference")?;
    let (mut se, mut rel, mut ae, mut sa, mut sb) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (pa, pb) in image.pixels.iter().zip(&reference.pixels) {
        for c in 0..3 {
            let a = pa[c] as f64;
            let b = pb[c] as f64;
            let d = a - b;
            se += d * d;
            rel += d * d / (b * b + 0.01);
            ae += d.abs();
            sa += a;
            sb += b;
        }
    }
    let n = (image.pixels.len() * 3) as f64;
    let mean_ref = sb / n;
    if mean_ref.is_nan() || mean_ref <= 0.0 {
        return Err(ImageError::BlackReference { mean: mean_ref });
    }
    let rmse = (se / n).sqrt();
    Ok(Metrics {
        rmse,
        rel_rmse: rmse / mean_ref,
        relmse: rel / n,
        mae: ae / n,
        mean_ratio: (sa / n) / mean_ref,
    })
}

/// Error metrics on block means: the image and the reference are averaged
/// over `block x block` squares first (a partial square at the right or
/// bottom edge is dropped), so that pixel noise of a converged reference
/// averages out while structured error (blotches, bias) stays; blocks with
/// an excluded pixel (for example an emitter seen directly, exact in every
/// mode) are left out.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BlockMetrics {
    /// Side of the blocks, in pixels.
    pub block: u32,
    /// Blocks compared.
    pub blocks: u64,
    /// RMSE over blocks and channels of the block means, divided by the mean
    /// of the reference over the compared blocks.
    pub rel_rmse: f64,
    /// `mean(image) / mean(reference)` over the compared blocks.
    pub mean_ratio: f64,
}

/// Compares `image` with `reference` on block means (see
/// [`BlockMetrics`]); `exclude`, if given, has one flag per pixel. Fails as
/// [`compare`] does, and if no block is left.
pub fn compare_blocks(
    image: &Image,
    reference: &Image,
    block: u32,
    exclude: Option<&[bool]>,
) -> Result<BlockMetrics, ImageError> {
    compare(image, reference)?;
    let block = block.max(1);
    let (w, h) = (image.width as usize, image.height as usize);
    let b = block as usize;
    let (mut se, mut sa, mut sb, mut blocks) = (0.0f64, 0.0f64, 0.0f64, 0u64);
    for by in 0..h / b {
        for bx in 0..w / b {
            let mut ma = [0.0f64; 3];
            let mut mb = [0.0f64; 3];
            let mut skip = false;
            for y in by * b..(by + 1) * b {
                for x in bx * b..(bx + 1) * b {
                    let i = y * w + x;
                    skip |= exclude.is_some_and(|e| e.get(i).copied().unwrap_or(false));
                    for c in 0..3 {
                        ma[c] += f64::from(image.pixels[i][c]);
                        mb[c] += f64::from(reference.pixels[i][c]);
                    }
                }
            }
            if skip {
                continue;
            }
            let n = (b * b) as f64;
            for c in 0..3 {
                let d = (ma[c] - mb[c]) / n;
                se += d * d;
                sa += ma[c] / n;
                sb += mb[c] / n;
            }
            blocks += 1;
        }
    }
    let n = (blocks * 3) as f64;
    let mean_ref = sb / n;
    if blocks == 0 || mean_ref.is_nan() || mean_ref <= 0.0 {
        return Err(ImageError::BlackReference { mean: mean_ref });
    }
    Ok(BlockMetrics {
        block,
        blocks,
        rel_rmse: (se / n).sqrt() / mean_ref,
        mean_ratio: sa / sb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Rng;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lls-image-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn dark_pixels_are_those_below_half_of_a_lit_reference() {
        let mut r = Image::new(4, 1);
        r.pixels = vec![[1.0; 3], [1.0; 3], [1.0; 3], [0.0; 3]];
        let mut a = Image::new(4, 1);
        a.pixels = vec![[0.4; 3], [0.6; 3], [1.0, 0.0, 0.0], [0.0; 3]];
        // 0.4 < 0.5; 0.6 is not; (1, 0, 0) averages 1/3; a black
        // reference pixel cannot be darker.
        assert_eq!(dark_pixels(&a, &r), 2);
        assert_eq!(dark_pixels(&r, &r), 0);
    }

    #[test]
    fn block_metrics_average_noise_and_skip_excluded_blocks() {
        // A reference and an image with zero-mean pixel noise in every 4x4
        // block: pixel error is large, block error zero.
        let mut a = Image::new(8, 8);
        let mut b = Image::new(8, 8);
        for (i, (pa, pb)) in a.pixels.iter_mut().zip(&mut b.pixels).enumerate() {
            let sign = if (i % 8 + i / 8) % 2 == 0 { 1.0 } else { -1.0 };
            *pb = [1.0; 3];
            *pa = [1.0 + 0.5 * sign; 3];
        }
        let px = compare(&a, &b).unwrap();
        assert!((px.rel_rmse - 0.5).abs() < 1e-9);
        let bl = compare_blocks(&a, &b, 4, None).unwrap();
        assert_eq!(bl.blocks, 4);
        assert!(bl.rel_rmse < 1e-12 && (bl.mean_ratio - 1.0).abs() < 1e-12);
        // A uniform 10 % excess is a block error of 0.1 and a mean ratio 1.1.
        for p in &mut a.pixels {
            *p = [1.1; 3];
        }
        let bl = compare_blocks(&a, &b, 4, None).unwrap();
        assert!((bl.rel_rmse - 0.1).abs() < 1e-6 && (bl.mean_ratio - 1.1).abs() < 1e-6);
        // One bad pixel in the first block; excluded, the rest is exact.
        a.pixels.iter_mut().for_each(|p| *p = [1.0; 3]);
        a.pixels[0] = [100.0; 3];
        assert!(compare_blocks(&a, &b, 4, None).unwrap().rel_rmse > 1.0);
        let mut ex = vec![false; 64];
        ex[0] = true;
        let bl = compare_blocks(&a, &b, 4, Some(&ex)).unwrap();
        assert_eq!(bl.blocks, 3);
        assert_eq!(bl.rel_rmse, 0.0);
        // Everything excluded: an error, not a NaN.
        assert!(compare_blocks(&a, &b, 4, Some(&[true; 64])).is_err());
    }

    fn noisy(width: u32, height: u32, seed: u64) -> Image {
        let mut rng = Rng::new(seed, 0, 0);
        let mut img = Image::new(width, height);
        for p in &mut img.pixels {
            *p = [rng.next_f32() * 10.0, rng.next_f32(), rng.next_f32() * 1e-3];
        }
        img
    }

    #[test]
    fn exr_round_trip_is_bit_exact() {
        let dir = temp_dir("exr");
        let mut img = noisy(37, 23, 1);
        img.pixels[0] = [0.0, f32::MIN_POSITIVE, 65504.0 * 4.0];
        img.pixels[1] = [1e-40, 3.0e38, 0.1];
        let path = dir.join("a.exr");
        img.write_exr(&path).unwrap();
        let back = Image::read_exr(&path).unwrap();
        assert_eq!(back.width, 37);
        assert_eq!(back.height, 23);
        for (a, b) in img.pixels.iter().zip(&back.pixels) {
            for c in 0..3 {
                assert_eq!(a[c].to_bits(), b[c].to_bits());
            }
        }
        // The same pixels give the same file bytes, write after write (the
        // chunks are written in line order, not as compressor threads
        // finish), so a farm can check frames by hash.
        let bytes = std::fs::read(&path).unwrap();
        let big = noisy(512, 300, 2);
        let big_path = dir.join("big.exr");
        big.write_exr(&big_path).unwrap();
        let big_bytes = std::fs::read(&big_path).unwrap();
        for _ in 0..8 {
            big.write_exr(&big_path).unwrap();
            assert!(std::fs::read(&big_path).unwrap() == big_bytes);
        }
        std::fs::remove_file(&big_path).unwrap();
        // Overwriting works and leaves no temporary files behind.
        img.write_exr(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exr_errors() {
        let dir = temp_dir("exr-err");
        let bad = dir.join("bad.exr");
        std::fs::write(&bad, b"not an exr").unwrap();
        assert!(matches!(Image::read_exr(&bad), Err(ImageError::Exr { .. })));
        assert!(Image::read_exr(&dir.join("missing.exr")).is_err());
        let e = Image::new(0, 0)
            .write_exr(&dir.join("empty.exr"))
            .unwrap_err();
        assert!(matches!(e, ImageError::BadSize { .. }));
        // Writing into a missing directory fails cleanly.
        let e = noisy(2, 2, 0)
            .write_exr(&dir.join("no/such/dir.exr"))
            .unwrap_err();
        assert!(e.to_string().contains("dir.exr"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn png_writes_srgb_values() {
        let dir = temp_dir("png");
        let mut img = Image::new(4, 2);
        img.pixels[0] = [0.0, 1.0, 0.5];
        img.pixels[1] = [f32::NAN, -1.0, 100.0];
        img.pixels[2] = [0.25, 0.25, 0.25];
        let path = dir.join("p.png");
        img.write_png(&path, 0.0).unwrap();
        let decoder = png::Decoder::new(std::fs::File::open(&path).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (4, 2));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(&buf[0..3], &[0, 255, 188]);
        assert_eq!(&buf[3..6], &[0, 0, 255]);
        assert_eq!(&buf[6..9], &[137, 137, 137]);
        // One stop of exposure doubles 0.25 to 0.5.
        img.write_png(&path, 1.0).unwrap();
        let mut reader = png::Decoder::new(std::fs::File::open(&path).unwrap())
            .read_info()
            .unwrap();
        reader.next_frame(&mut buf).unwrap();
        assert_eq!(&buf[6..9], &[188, 188, 188]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn srgb_curve_reference_values() {
        assert_eq!(to_srgb8(0.0, 1.0), 0);
        assert_eq!(to_srgb8(1.0, 1.0), 255);
        assert_eq!(to_srgb8(0.5, 1.0), 188);
        assert_eq!(to_srgb8(0.0031308, 1.0), 10);
        assert_eq!(to_srgb8(0.18, 1.0), 118);
    }

    #[test]
    fn metrics_by_hand() {
        // Image a = [1,2,3], [0,0,0]; reference b = [1,1,1], [1,1,1].
        let a = Image {
            width: 2,
            height: 1,
            pixels: vec![[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]],
        };
        let b = Image {
            width: 2,
            height: 1,
            pixels: vec![[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]],
        };
        let m = compare(&a, &b).unwrap();
        // Differences 0,1,2,-1,-1,-1: squares sum 0+1+4+1+1+1 = 8 over 6.
        let rmse = (8.0f64 / 6.0).sqrt();
        assert!((m.rmse - rmse).abs() < 1e-12);
        assert!((m.rel_rmse - rmse / 1.0).abs() < 1e-12);
        assert!((m.relmse - 8.0 / 1.01 / 6.0).abs() < 1e-12);
        assert!((m.mae - 6.0 / 6.0).abs() < 1e-12);
        assert!((m.mean_ratio - 1.0).abs() < 1e-12);
        // Scaling the reference by 2: ref mean 2, image mean 1.
        let b2 = Image {
            width: 2,
            height: 1,
            pixels: vec![[2.0; 3], [2.0; 3]],
        };
        let m = compare(&a, &b2).unwrap();
        // Differences -1,0,1,-2,-2,-2: squares 1+0+1+4+4+4 = 14.
        assert!((m.rmse - (14.0f64 / 6.0).sqrt()).abs() < 1e-12);
        assert!((m.rel_rmse - (14.0f64 / 6.0).sqrt() / 2.0).abs() < 1e-12);
        assert!((m.relmse - 14.0 / 4.01 / 6.0).abs() < 1e-12);
        assert!((m.mae - 8.0 / 6.0).abs() < 1e-12);
        assert!((m.mean_ratio - 0.5).abs() < 1e-12);
    }

    #[test]
    fn compare_identical_and_brute_force() {
        let a = noisy(16, 8, 2);
        let m = compare(&a, &a).unwrap();
        assert_eq!(
            (m.rmse, m.relmse, m.mae, m.mean_ratio),
            (0.0, 0.0, 0.0, 1.0)
        );
        let b = noisy(16, 8, 3);
        let m = compare(&a, &b).unwrap();
        let fa: Vec<f64> = a.pixels.iter().flatten().map(|&v| v as f64).collect();
        let fb: Vec<f64> = b.pixels.iter().flatten().map(|&v| v as f64).collect();
        let n = fa.len() as f64;
        let mse: f64 = fa
            .iter()
            .zip(&fb)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            / n;
        let mean_b: f64 = fb.iter().sum::<f64>() / n;
        assert!((m.rmse - mse.sqrt()).abs() < 1e-12);
        assert!((m.rel_rmse - mse.sqrt() / mean_b).abs() < 1e-12);
        let ma = a.mean();
        let mb = b.mean();
        assert!((m.mean_ratio - (ma[0] + ma[1] + ma[2]) / (mb[0] + mb[1] + mb[2])).abs() < 1e-12);
    }

    #[test]
    fn compare_errors() {
        let a = noisy(4, 4, 1);
        let b = noisy(4, 5, 1);
        assert!(matches!(
            compare(&a, &b),
            Err(ImageError::SizeMismatch { .. })
        ));
        let black = Image::new(4, 4);
        assert!(matches!(
            compare(&a, &black),
            Err(ImageError::BlackReference { .. })
        ));
        let mut nan = a.clone();
        nan.pixels[5] = [0.0, f32::NAN, 0.0];
        match compare(&nan, &a) {
            Err(ImageError::NonFinite { x: 1, y: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
        let broken = Image {
            width: 4,
            height: 4,
            pixels: vec![],
        };
        assert!(matches!(
            compare(&broken, &a),
            Err(ImageError::BadSize { .. })
        ));
    }

    #[test]
    fn mean_and_finite_checks() {
        let mut img = Image::new(2, 2);
        img.pixels = vec![
            [1.0, 0.0, 4.0],
            [3.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [0.0, 2.0, 0.0],
        ];
        assert_eq!(img.mean(), [1.0, 1.0, 1.0]);
        assert!(img.is_finite_nonneg());
        assert_eq!(img.get(1, 0), Some([3.0, 0.0, 0.0]));
        assert_eq!(img.get(2, 0), None);
        img.pixels[3][1] = -0.5;
        assert!(!img.is_finite_nonneg());
        img.pixels[3][1] = f32::INFINITY;
        assert!(!img.is_finite_nonneg());
        assert_eq!(Image::new(0, 0).mean(), [0.0; 3]);
    }
}
