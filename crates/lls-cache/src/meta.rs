//! The record of the `meta` section: bincode 2 (standard configuration,
//! serde) of, in this order, the [`CacheMeta`] fields `producer`,
//! `scene_name`, `scene_hash`, `seed`, `light_paths`, `max_bounces`,
//! `cells`, `cell_samples`, `cut_error`, then the [`BakedFrame`] (the cell
//! rule's `normal_cos`, `plane_slope`, `max_dist`, then `cell_reach`,
//! `scene_center`, `scene_radius`, `fallback_clamp`,
//! `fallback_light_clamp`, `direct_from_emitters`), then `stats`.
//! `cache-format.md` documents each field.

use std::collections::BTreeMap;
use std::path::Path;

use crate::format::META_LIMIT;
use crate::{BakedFrame, CacheError, CacheMeta};

/// The record as it is encoded (borrowed) and decoded (owned).
type Record<S, M> = (S, S, u64, u64, u64, u32, u32, u32, f32, BakedFrame, M);

/// Encodes the `meta` section of a cache (`path` names it in errors).
pub(crate) fn encode(
    path: &Path,
    meta: &CacheMeta,
    frame: &BakedFrame,
) -> Result<Vec<u8>, CacheError> {
    let m = meta;
    let record: Record<&str, &BTreeMap<String, f64>> = (
        &m.producer,
        &m.scene_name,
        m.scene_hash,
        m.seed,
        m.light_paths,
        m.max_bounces,
        m.cells,
        m.cell_samples,
        m.cut_error,
        *frame,
        &m.stats,
    );
    let bytes =
        bincode::serde::encode_to_vec(record, bincode::config::standard()).map_err(|e| {
            CacheError::Meta {
                path: path.to_path_buf(),
                detail: format!("cannot encode: {e}"),
            }
        })?;
    if bytes.len() > META_LIMIT {
        return Err(CacheError::Meta {
            path: path.to_path_buf(),
            detail: format!(
                "encodes to {} bytes, more than the {META_LIMIT}-byte limit",
                bytes.len()
            ),
        });
    }
    Ok(bytes)
}

/// Decodes a `meta` section, which must be exactly one record.
pub(crate) fn decode(path: &Path, bytes: &[u8]) -> Result<(CacheMeta, BakedFrame), CacheError> {
    let bad = |detail: String| CacheError::Meta {
        path: path.to_path_buf(),
        detail,
    };
    let config = bincode::config::standard().with_limit::<META_LIMIT>();
    let (record, used): (Record<String, BTreeMap<String, f64>>, usize) =
        bincode::serde::decode_from_slice(bytes, config)
            .map_err(|e| bad(format!("does not decode: {e}")))?;
    if used != bytes.len() {
        return Err(bad(format!(
            "{} bytes left over after decoding",
            bytes.len() - used
        )));
    }
    let (producer, scene_name, scene_hash, seed, light_paths, max_bounces, cells, cell_samples) = (
        record.0, record.1, record.2, record.3, record.4, record.5, record.6, record.7,
    );
    let cut_error = record.8;
    let meta = CacheMeta {
        producer,
        scene_name,
        scene_hash,
        seed,
        light_paths,
        max_bounces,
        cells,
        cell_samples,
        cut_error,
        stats: record.10,
    };
    Ok((meta, record.9))
}
