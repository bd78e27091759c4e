//! Binary glTF 2.0 (GLB) for a [`SurfaceMesh`]: what the server stores and the client downloads.
//!
//! Layout written by [`write_glb`] (and the only layout [`read_glb`] accepts):
//! - the 12-byte header (`glTF`, version 2, total length), a JSON chunk padded with spaces to a
//!   multiple of 4 bytes, a BIN chunk padded with zeros;
//! - one buffer (the BIN chunk) with three views: positions (`FLOAT` `VEC3`, with the `min`/`max`
//!   glTF requires), intensities (the custom attribute `_INTENSITY`, `FLOAT` `SCALAR`), indices
//!   (`UNSIGNED_INT` `SCALAR`, triangles);
//! - one mesh with one triangle primitive, one node, one scene.
//!
//! Vertex data stay in the lidar frame (x forward, y left, z up, metres). glTF is y-up, so the
//! node carries a rotation of −90° about x that stands the scene upright in a generic viewer;
//! [`read_glb`] ignores node transforms and returns the lidar-frame data as written.
//! A mesh without triangles is written as a scene with one empty node and no buffer.

use super::{InvalidMesh, SurfaceMesh};
use serde_json::Value as Json;

const MAGIC: u32 = 0x4654_6C67; // "glTF"
const VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const FLOAT: u64 = 5126;
const UNSIGNED_INT: u64 = 5125;
const TRIANGLES: u64 = 4;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
/// The custom vertex attribute that holds the lidar intensity.
pub const INTENSITY_ATTRIBUTE: &str = "_INTENSITY";

/// Why bytes are not a GLB file of the layout [`write_glb`] produces.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GlbError {
    /// Fewer bytes than the 12-byte header and the first chunk header need.
    #[error("a GLB file needs at least 20 bytes, got {len}")]
    TooShort { len: usize },
    /// The first four bytes are not `glTF`.
    #[error("not a GLB file: magic is {found:#010x}, expected 0x46546c67 (\"glTF\")")]
    BadMagic { found: u32 },
    /// Only glTF 2 is read.
    #[error("GLB version {version} is not supported (expected 2)")]
    UnsupportedVersion { version: u32 },
    /// The header's length disagrees with the number of bytes (a truncated download).
    #[error("the GLB header says {header} bytes but {actual} were given")]
    LengthMismatch { header: usize, actual: usize },
    /// A chunk is malformed: wrong type, misaligned, or runs past the end.
    #[error("bad GLB chunk: {what}")]
    BadChunk { what: String },
    /// The JSON chunk is not valid JSON.
    #[error("the GLB JSON chunk is invalid at byte {offset}: {message}")]
    Json {
        offset: usize,
        message: &'static str,
    },
    /// Valid glTF, but not the layout this reader accepts (see the module docs).
    #[error("unsupported glTF content: {what}")]
    Unsupported { what: String },
    /// An accessor or buffer view points outside the data.
    #[error("glTF data out of bounds: {what}")]
    OutOfBounds { what: String },
    /// The decoded mesh breaks an invariant (index out of range, degenerate triangle, …).
    #[error("the GLB mesh is invalid: {0}")]
    InvalidMesh(#[from] InvalidMesh),
}

/// Writes the mesh as a GLB file (see the module docs). `mesh` should satisfy
/// [`SurfaceMesh::validate`], as [`super::build_mesh`]'s output does; non-finite bounds are
/// written as 0 so the JSON stays valid.
pub fn write_glb(mesh: &SurfaceMesh) -> Vec<u8> {
    debug_assert_eq!(mesh.vertices_m.len(), mesh.vertex_intensities.len());
    let num_vertices = mesh.vertices_m.len();
    let has_geometry = !mesh.triangles.is_empty() && num_vertices > 0;
    let mut bin = Vec::new();
    let json = if has_geometry {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        bin.reserve(num_vertices * 16 + mesh.triangles.len() * 12);
        for p in &mesh.vertices_m {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
                bin.extend_from_slice(&p[k].to_le_bytes());
            }
        }
        let positions_len = bin.len();
        for k in 0..num_vertices {
            let intensity = mesh.vertex_intensities.get(k).copied().unwrap_or(0.0);
            bin.extend_from_slice(&intensity.to_le_bytes());
        }
        let intensities_len = bin.len() - positions_len;
        for tri in &mesh.triangles {
            for &v in tri {
                bin.extend_from_slice(&v.to_le_bytes());
            }
        }
        let indices_len = bin.len() - positions_len - intensities_len;
        // Exact decimal forms of the f32 values, so min/max equal the data bit for bit.
        let num = |x: f32| {
            if x.is_finite() {
                format!("{}", f64::from(x))
            } else {
                "0".to_owned()
            }
        };
        let vec3 = |v: [f32; 3]| format!("[{},{},{}]", num(v[0]), num(v[1]), num(v[2]));
        format!(
            concat!(
                r#"{{"asset":{{"version":"2.0","generator":"xrcal"}},"scene":0,"scenes":[{{"nodes":[0]}}],"#,
                r#""nodes":[{{"name":"lidar","mesh":0,"rotation":[-0.7071067811865476,0,0,0.7071067811865476]}}],"#,
                r#""meshes":[{{"name":"surface","primitives":[{{"attributes":{{"POSITION":0,"{intensity}":1}},"indices":2,"mode":4}}]}}],"#,
                r#""buffers":[{{"byteLength":{buffer_len}}}],"#,
                r#""bufferViews":["#,
                r#"{{"buffer":0,"byteOffset":0,"byteLength":{positions_len},"target":{array}}},"#,
                r#"{{"buffer":0,"byteOffset":{positions_len},"byteLength":{intensities_len},"target":{array}}},"#,
                r#"{{"buffer":0,"byteOffset":{indices_offset},"byteLength":{indices_len},"target":{element}}}],"#,
                r#""accessors":["#,
                r#"{{"bufferView":0,"componentType":5126,"count":{vertices},"type":"VEC3","min":{min},"max":{max}}},"#,
                r#"{{"bufferView":1,"componentType":5126,"count":{vertices},"type":"SCALAR"}},"#,
                r#"{{"bufferView":2,"componentType":5125,"count":{indices},"type":"SCALAR"}}]}}"#
            ),
            intensity = INTENSITY_ATTRIBUTE,
            buffer_len = bin.len(),
            positions_len = positions_len,
            intensities_len = intensities_len,
            indices_offset = positions_len + intensities_len,
            indices_len = indices_len,
            array = ARRAY_BUFFER,
            element = ELEMENT_ARRAY_BUFFER,
            vertices = num_vertices,
            indices = mesh.triangles.len() * 3,
            min = vec3(lo),
            max = vec3(hi),
        )
    } else {
        r#"{"asset":{"version":"2.0","generator":"xrcal"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"name":"lidar"}]}"#
            .to_owned()
    };

    let mut json = json.into_bytes();
    json.resize(json.len().next_multiple_of(4), b' ');
    let bin_padded_len = bin.len().next_multiple_of(4);
    let total = 12 + 8 + json.len() + if has_geometry { 8 + bin_padded_len } else { 0 };
    let mut out = Vec::with_capacity(total);
    let le = |v: usize| (v as u32).to_le_bytes();
    out.extend_from_slice(&MAGIC.to_le_bytes());
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&le(total));
    out.extend_from_slice(&le(json.len()));
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json);
    if has_geometry {
        out.extend_from_slice(&le(bin_padded_len));
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(&bin);
        out.resize(total, 0);
    }
    debug_assert_eq!(out.len(), total);
    out
}

fn u32_at(bytes: &[u8], offset: usize) -> Option<u32> {
    let b = bytes.get(offset..offset + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// Reads a GLB file written by [`write_glb`]. Strict: the header, chunk alignment, the one-mesh
/// layout, component types, bounds of every view and accessor, and the mesh invariants are all
/// checked; nothing is allocated beyond what the input's size allows.
///
/// # Errors
/// [`GlbError`] saying what is wrong.
pub fn read_glb(bytes: &[u8]) -> Result<SurfaceMesh, GlbError> {
    check_header(bytes)?;
    let chunks = split_chunks(bytes)?;
    let root = parse_json(chunks.json)?;
    if root
        .get("asset")
        .and_then(|a| a.get("version"))
        .and_then(Json::as_str)
        != Some("2.0")
    {
        return Err(unsupported("asset.version must be \"2.0\""));
    }
    let Some(mesh) = mesh_accessors(&root)? else {
        return Ok(SurfaceMesh::default());
    };
    let bin = buffer_data(&root, chunks.bin)?;
    let views = json_array(&root, "bufferViews");
    let accessors = json_array(&root, "accessors");

    let positions = read_accessor(bin, views, accessors, mesh.position, FLOAT, "VEC3")?;
    let indices = read_accessor(bin, views, accessors, mesh.index, UNSIGNED_INT, "SCALAR")?;
    let num_vertices = positions.len() / 3;
    let vertex_intensities = match mesh.intensity {
        Some(a) => {
            let raw = read_accessor(bin, views, accessors, a, FLOAT, "SCALAR")?;
            if raw.len() != num_vertices {
                return Err(unsupported("_INTENSITY and POSITION have different counts"));
            }
            raw.into_iter().map(f32::from_bits).collect()
        }
        None => vec![0.0; num_vertices],
    };
    if indices.len() % 3 != 0 {
        return Err(unsupported("the index count is not a multiple of 3"));
    }
    let surface = SurfaceMesh {
        vertices_m: positions
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]].map(f32::from_bits))
            .collect(),
        vertex_intensities,
        triangles: indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
    };
    surface.validate()?;
    Ok(surface)
}

/// A [`GlbError::Unsupported`] saying `what`.
fn unsupported(what: &str) -> GlbError {
    GlbError::Unsupported {
        what: what.to_owned(),
    }
}

/// A [`GlbError::BadChunk`] saying `what`.
fn bad_chunk(what: String) -> GlbError {
    GlbError::BadChunk { what }
}

/// The 12-byte header: magic, version 2, and a length equal to the bytes given.
fn check_header(bytes: &[u8]) -> Result<(), GlbError> {
    if bytes.len() < 20 {
        return Err(GlbError::TooShort { len: bytes.len() });
    }
    let magic = u32_at(bytes, 0).unwrap_or(0);
    if magic != MAGIC {
        return Err(GlbError::BadMagic { found: magic });
    }
    let version = u32_at(bytes, 4).unwrap_or(0);
    if version != VERSION {
        return Err(GlbError::UnsupportedVersion { version });
    }
    let header_len = u32_at(bytes, 8).unwrap_or(0) as usize;
    if header_len != bytes.len() {
        return Err(GlbError::LengthMismatch {
            header: header_len,
            actual: bytes.len(),
        });
    }
    Ok(())
}

/// The data of a GLB file's JSON and BIN chunks.
struct Chunks<'a> {
    json: Option<&'a [u8]>,
    bin: Option<&'a [u8]>,
}

/// The chunks after the header: JSON first, then optionally BIN; unknown chunk types after them
/// are skipped.
fn split_chunks(bytes: &[u8]) -> Result<Chunks<'_>, GlbError> {
    let mut offset = 12;
    let mut chunks = Chunks {
        json: None,
        bin: None,
    };
    let mut index = 0;
    while offset < bytes.len() {
        let (Some(len), Some(kind)) = (u32_at(bytes, offset), u32_at(bytes, offset + 4)) else {
            return Err(bad_chunk(format!(
                "chunk {index} header at byte {offset} is cut off"
            )));
        };
        let len = len as usize;
        if !len.is_multiple_of(4) {
            return Err(bad_chunk(format!(
                "chunk {index} length {len} is not a multiple of 4"
            )));
        }
        let data = bytes.get(offset + 8..offset + 8 + len).ok_or_else(|| {
            bad_chunk(format!(
                "chunk {index} ({len} bytes) runs past the end of the file"
            ))
        })?;
        match (index, kind) {
            (0, CHUNK_JSON) => chunks.json = Some(data),
            (0, _) => {
                return Err(bad_chunk(format!(
                    "the first chunk has type {kind:#010x}, expected JSON"
                )));
            }
            (1, CHUNK_BIN) => chunks.bin = Some(data),
            (_, CHUNK_JSON | CHUNK_BIN) => {
                return Err(bad_chunk(format!(
                    "chunk {index} repeats a JSON or BIN chunk"
                )));
            }
            _ => {}
        }
        offset += 8 + len;
        index += 1;
    }
    Ok(chunks)
}

/// The JSON chunk, parsed.
fn parse_json(json_chunk: Option<&[u8]>) -> Result<Json, GlbError> {
    let json_bytes = json_chunk.ok_or_else(|| bad_chunk("the JSON chunk is missing".to_owned()))?;
    let text = std::str::from_utf8(json_bytes).map_err(|e| GlbError::Json {
        offset: e.valid_up_to(),
        message: "the JSON chunk is not UTF-8",
    })?;
    serde_json::from_str(text).map_err(|e| GlbError::Json {
        offset: e.column(),
        message: "the JSON chunk is not valid JSON",
    })
}

/// The accessors of the one mesh's one triangle primitive.
struct MeshAccessors {
    position: usize,
    index: usize,
    intensity: Option<usize>,
}

/// The accessors of the file's one mesh, or `None` when it has no mesh (an empty surface).
fn mesh_accessors(root: &Json) -> Result<Option<MeshAccessors>, GlbError> {
    let meshes = match root.get("meshes") {
        None => return Ok(None),
        Some(m) => m
            .as_array()
            .map(Vec::as_slice)
            .ok_or_else(|| unsupported("meshes must be an array"))?,
    };
    let [mesh] = meshes else {
        return Err(unsupported(&format!(
            "expected exactly one mesh, found {}",
            meshes.len()
        )));
    };
    let primitives = json_array(mesh, "primitives");
    let [primitive] = primitives else {
        return Err(unsupported(&format!(
            "expected exactly one primitive, found {}",
            primitives.len()
        )));
    };
    if let Some(mode) = primitive.get("mode")
        && mode.as_u64() != Some(TRIANGLES)
    {
        return Err(unsupported("the primitive mode must be 4 (triangles)"));
    }
    let attributes = primitive
        .get("attributes")
        .ok_or_else(|| unsupported("the primitive has no attributes"))?;
    let accessor_index = |value: Option<&Json>, what: &str| {
        value
            .and_then(Json::as_u64)
            .map(|v| v as usize)
            .ok_or_else(|| unsupported(what))
    };
    let position = accessor_index(attributes.get("POSITION"), "POSITION is missing")?;
    let index = accessor_index(primitive.get("indices"), "the primitive has no indices")?;
    let intensity = match attributes.get(INTENSITY_ATTRIBUTE) {
        None => None,
        some => Some(accessor_index(
            some,
            "_INTENSITY must be an accessor index",
        )?),
    };
    Ok(Some(MeshAccessors {
        position,
        index,
        intensity,
    }))
}

/// The one buffer's bytes: the BIN chunk, less its padding.
fn buffer_data<'a>(root: &Json, bin_chunk: Option<&'a [u8]>) -> Result<&'a [u8], GlbError> {
    let buffers = json_array(root, "buffers");
    let [buffer] = buffers else {
        return Err(unsupported(&format!(
            "expected exactly one buffer, found {}",
            buffers.len()
        )));
    };
    if buffer.get("uri").is_some() {
        return Err(unsupported(
            "the buffer must be the GLB BIN chunk, not an external uri",
        ));
    }
    let bin = bin_chunk.ok_or_else(|| bad_chunk("the BIN chunk is missing".to_owned()))?;
    let buffer_len = buffer
        .get("byteLength")
        .and_then(Json::as_u64)
        .ok_or_else(|| unsupported("buffer byteLength"))?;
    if buffer_len as usize > bin.len() || bin.len() - buffer_len as usize >= 4 {
        return Err(GlbError::OutOfBounds {
            what: format!(
                "buffer byteLength {buffer_len} does not match the {}-byte BIN chunk",
                bin.len()
            ),
        });
    }
    Ok(&bin[..buffer_len as usize])
}

/// The array `key` of a JSON object (empty when missing or not an array).
fn json_array<'a>(object: &'a Json, key: &str) -> &'a [Json] {
    object
        .get(key)
        .and_then(Json::as_array)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

/// The raw 32-bit little-endian words of an accessor (`components × count`), after checking its
/// type and bounds.
fn read_accessor(
    bin: &[u8],
    views: &[Json],
    accessors: &[Json],
    index: usize,
    component_type: u64,
    kind: &str,
) -> Result<Vec<u32>, GlbError> {
    let unsupported = |what: String| GlbError::Unsupported { what };
    let out_of_bounds = |what: String| GlbError::OutOfBounds { what };
    let accessor = accessors
        .get(index)
        .ok_or_else(|| out_of_bounds(format!("accessor {index} does not exist")))?;
    if accessor.get("componentType").and_then(Json::as_u64) != Some(component_type) {
        return Err(unsupported(format!(
            "accessor {index} must have componentType {component_type}"
        )));
    }
    if accessor.get("type").and_then(Json::as_str) != Some(kind) {
        return Err(unsupported(format!(
            "accessor {index} must have type {kind}"
        )));
    }
    if accessor.get("sparse").is_some() || accessor.get("normalized") == Some(&Json::Bool(true)) {
        return Err(unsupported(format!(
            "accessor {index} is sparse or normalized"
        )));
    }
    let components = if kind == "VEC3" { 3 } else { 1 };
    let element_len = 4 * components;
    let count = accessor
        .get("count")
        .and_then(Json::as_u64)
        .filter(|&c| c >= 1)
        .ok_or_else(|| unsupported(format!("accessor {index} needs a count >= 1")))?;
    let accessor_offset = accessor
        .get("byteOffset")
        .map_or(Some(0), Json::as_u64)
        .unwrap_or(u64::MAX);
    let view_index = accessor
        .get("bufferView")
        .and_then(Json::as_u64)
        .ok_or_else(|| unsupported(format!("accessor {index} needs a bufferView")))?;
    let view = views
        .get(view_index as usize)
        .ok_or_else(|| out_of_bounds(format!("bufferView {view_index} does not exist")))?;
    if view.get("buffer").and_then(Json::as_u64) != Some(0) {
        return Err(unsupported(format!(
            "bufferView {view_index} must use buffer 0"
        )));
    }
    if let Some(stride) = view.get("byteStride")
        && stride.as_u64() != Some(element_len as u64)
    {
        return Err(unsupported(format!(
            "bufferView {view_index} must be tightly packed"
        )));
    }
    let view_offset = view
        .get("byteOffset")
        .map_or(Some(0), Json::as_u64)
        .unwrap_or(u64::MAX);
    let view_len = view
        .get("byteLength")
        .and_then(Json::as_u64)
        .ok_or_else(|| unsupported(format!("bufferView {view_index} needs a byteLength")))?;
    let view_end = view_offset
        .checked_add(view_len)
        .filter(|&e| e <= bin.len() as u64);
    let Some(view_end) = view_end else {
        return Err(out_of_bounds(format!(
            "bufferView {view_index} ({view_offset} + {view_len} bytes) exceeds the {}-byte buffer",
            bin.len()
        )));
    };
    let data_len = count.checked_mul(element_len as u64);
    let start = view_offset.checked_add(accessor_offset);
    let end = match (start, data_len) {
        (Some(s), Some(l)) => s.checked_add(l).filter(|&e| e <= view_end),
        _ => None,
    };
    let (Some(start), Some(end)) = (start, end) else {
        return Err(out_of_bounds(format!(
            "accessor {index} ({count} × {element_len} bytes) exceeds its bufferView"
        )));
    };
    if start % 4 != 0 {
        return Err(out_of_bounds(format!(
            "accessor {index} starts at byte {start}, not a multiple of 4"
        )));
    }
    Ok(bin[start as usize..end as usize]
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> SurfaceMesh {
        SurfaceMesh {
            vertices_m: vec![
                [10.0, 0.1, -0.3],
                [10.0, 0.2, -0.3],
                [10.0, 0.1, 0.25],
                [9.5, 0.2, 0.3],
            ],
            vertex_intensities: vec![0.5, 12.0, 0.0, 255.0],
            triangles: vec![[0, 1, 2], [1, 3, 2]],
        }
    }

    fn chunk(bytes: &[u8], offset: usize) -> (usize, u32) {
        (
            u32_at(bytes, offset).unwrap() as usize,
            u32_at(bytes, offset + 4).unwrap(),
        )
    }

    #[test]
    fn round_trip_is_exact() {
        let mesh = sample();
        let glb = write_glb(&mesh);
        assert_eq!(read_glb(&glb).unwrap(), mesh);
        let empty = SurfaceMesh::default();
        assert_eq!(read_glb(&write_glb(&empty)).unwrap(), empty);
    }

    #[test]
    fn header_and_chunks_are_aligned_and_padded() {
        let mesh = sample();
        let glb = write_glb(&mesh);
        assert_eq!(&glb[0..4], b"glTF");
        assert_eq!(u32_at(&glb, 4), Some(2));
        assert_eq!(u32_at(&glb, 8).unwrap() as usize, glb.len());
        assert_eq!(glb.len() % 4, 0);
        let (json_len, json_kind) = chunk(&glb, 12);
        assert_eq!(json_kind, CHUNK_JSON);
        assert_eq!(json_len % 4, 0);
        let json_text = std::str::from_utf8(&glb[20..20 + json_len]).unwrap();
        assert!(
            json_text.trim_end().ends_with('}'),
            "JSON padded with spaces only"
        );
        assert!(
            json_text[json_text.trim_end().len()..]
                .bytes()
                .all(|b| b == b' ')
        );
        let root: serde_json::Value = serde_json::from_str(json_text).unwrap();
        assert_eq!(root["asset"]["version"], "2.0");
        // min/max are the exact values of the f32 data.
        let bound = |key: &str| -> Vec<f64> {
            root["accessors"][0][key]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        };
        assert_eq!(bound("min"), [9.5, f64::from(0.1f32), f64::from(-0.3f32)]);
        assert_eq!(bound("max"), [10.0, f64::from(0.2f32), f64::from(0.3f32)]);
        assert_eq!(root["accessors"][2]["count"], 6);
        let bin_offset = 20 + json_len;
        assert_eq!(bin_offset % 4, 0);
        let (bin_len, bin_kind) = chunk(&glb, bin_offset);
        assert_eq!(bin_kind, CHUNK_BIN);
        assert_eq!(bin_len % 4, 0);
        assert_eq!(bin_offset + 8 + bin_len, glb.len());
        assert_eq!(root["buffers"][0]["byteLength"], 4 * 12 + 4 * 4 + 6 * 4);
    }

    #[test]
    fn rejects_broken_files() {
        let glb = write_glb(&sample());
        assert!(matches!(
            read_glb(&glb[..glb.len() - 4]),
            Err(GlbError::LengthMismatch { .. })
        ));
        assert!(matches!(
            read_glb(&glb[..10]),
            Err(GlbError::TooShort { .. })
        ));
        let mut bad = glb.clone();
        bad[0] = b'x';
        assert!(matches!(read_glb(&bad), Err(GlbError::BadMagic { .. })));
        let mut bad = glb.clone();
        bad[4] = 1;
        assert!(matches!(
            read_glb(&bad),
            Err(GlbError::UnsupportedVersion { version: 1 })
        ));
        // An index past the last vertex.
        let mut mesh = sample();
        mesh.triangles[1][1] = 4;
        assert!(matches!(
            read_glb(&write_glb(&mesh)),
            Err(GlbError::InvalidMesh(InvalidMesh::IndexOutOfRange {
                index: 4,
                ..
            }))
        ));
        // A chunk that claims more bytes than there are.
        let mut bad = glb.clone();
        let huge = (glb.len() as u32).to_le_bytes();
        bad[12..16].copy_from_slice(&huge);
        assert!(matches!(read_glb(&bad), Err(GlbError::BadChunk { .. })));
        // An accessor count larger than its view.
        let text = std::str::from_utf8(&glb[20..20 + chunk(&glb, 12).0]).unwrap();
        let edited = text.replacen("\"count\":6", "\"count\":9", 1);
        assert_eq!(edited.len(), text.len());
        let mut bad = glb.clone();
        bad[20..20 + edited.len()].copy_from_slice(edited.as_bytes());
        assert!(
            matches!(read_glb(&bad), Err(GlbError::OutOfBounds { .. })),
            "{:?}",
            read_glb(&bad)
        );
    }
}
