//! Triangle meshes for the render path: world-space vertices with normals and material indices, and
//! per-vertex normal generation (the lecture's algorithm, with its accumulator bug fixed).
//!
//! Everything here is plain CPU code; the glTF loader ([`crate::io::gltf`]) and the examples build
//! [`Mesh`]es, and the rasteriser uploads their [`Vertex`] arrays as they are.

use glam::DVec3;

/// One vertex in world space, laid out for a vertex buffer (28 bytes, no padding).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Vertex {
    /// World-space position.
    pub position: [f32; 3],
    /// Unit world-space normal.
    pub normal: [f32; 3],
    /// Index into the scene's material table.
    pub material: u32,
}

const _: () = assert!(std::mem::size_of::<Vertex>() == 28);

/// An indexed triangle list (counter-clockwise front faces), world space.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// The vertices.
    pub vertices: Vec<Vertex>,
    /// Three indices into `vertices` per triangle.
    pub indices: Vec<u32>,
}

impl Mesh {
    /// Checks what the rasteriser relies on: every index names a vertex (an index past the vertex
    /// buffer would make the GPU read out of bounds) and the counts fit in the u32 indices and the
    /// draw. `what` names the mesh in the error (a file, or `<scene>`).
    pub fn check(&self, what: &str) -> crate::Result<()> {
        if self.vertices.len() > u32::MAX as usize || self.indices.len() > u32::MAX as usize {
            return Err(crate::Error::Limit {
                what: format!("{what}: mesh vertices or indices"),
                value: self.vertices.len().max(self.indices.len()) as u64,
                limit: u32::MAX as u64,
                hint: String::new(),
            });
        }
        if let Some((k, &i)) =
            self.indices.iter().enumerate().find(|(_, &i)| i as usize >= self.vertices.len())
        {
            return Err(crate::Error::input(
                what,
                format!("mesh.indices[{k}]"),
                format!("index {i} is past the last of the mesh's {} vertices", self.vertices.len()),
            ));
        }
        Ok(())
    }

    /// Number of whole triangles (`indices.len() / 3`).
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// The axis-aligned bounds (min, max) of the vertices the triangles use, or `None` for a mesh
    /// without triangles. A vertex no triangle names is not drawn, so it does not count: a stray one
    /// far away would otherwise move the camera's framing and depth planes.
    pub fn bounds(&self) -> Option<(DVec3, DVec3)> {
        let mut it = self
            .indices
            .chunks_exact(3)
            .flatten()
            .filter_map(|&i| self.vertices.get(i as usize))
            .map(|v| DVec3::from(v.position.map(f64::from)));
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), p| (lo.min(p), hi.max(p))))
    }

    /// Appends `other`, offsetting its indices by the current vertex count.
    ///
    /// # Panics
    ///
    /// If the combined vertex count does not fit in a `u32` index.
    pub fn append(&mut self, other: Mesh) {
        let total = self.vertices.len() + other.vertices.len();
        assert!(total <= u32::MAX as usize + 1, "a mesh holds at most 2^32 vertices, {total} requested");
        let offset = self.vertices.len() as u32;
        if self.vertices.is_empty() && self.indices.is_empty() {
            *self = other;
            return;
        }
        self.vertices.extend_from_slice(&other.vertices);
        self.indices.extend(other.indices.iter().map(|&i| i.wrapping_add(offset)));
    }
}

fn to_f64(p: [f32; 3]) -> DVec3 {
    DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

fn to_f32(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// The unnormalised face normal (b - a) x (c - a) in f64, or `None` when it is zero or not finite.
fn face_cross(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<DVec3> {
    let (a, b, c) = (to_f64(a), to_f64(b), to_f64(c));
    let n = (b - a).cross(c - a);
    (n.is_finite() && n != DVec3::ZERO).then_some(n)
}

/// Unit face normal of the counter-clockwise triangle (a, b, c), or `None` if it is degenerate (zero
/// area, or coordinates so large or non-finite that the cross product is not finite).
pub fn face_normal(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<[f32; 3]> {
    let n = face_cross(a, b, c)?;
    let u = n / n.length();
    u.is_finite().then(|| to_f32(u))
}

/// Per-vertex normals the way the lecture means: for every counter-clockwise triangle (a, b, c) add the
/// unnormalised face normal (b - a) x (c - a) to each of its three vertices, then normalise.
///
/// The lecture's pseudo-code writes `N[v] += (N[v] + n)`, which doubles the accumulator at every step
/// and so weights a vertex's faces by 2^(k - i) in the order they are visited; the intent (and
/// Gouraud's) is the plain sum `N[v] += n`, which is what this computes. Because |(b - a) x (c - a)| is
/// twice the triangle's area, the sum is area-weighted by construction. Sums are kept in f64.
///
/// Degenerate triangles (zero or non-finite cross product) add nothing, and so do triangles with an
/// index outside `positions` and a trailing incomplete triangle. A vertex whose sum is zero (its faces
/// cancel, or it belongs only to degenerate triangles) gets the unit normal of the first
/// non-degenerate face it belongs to, and (0, 0, 1) if it has none (unreferenced vertices too).
///
/// Returns one unit normal per position.
pub fn vertex_normals(positions: &[[f32; 3]], indices: &[u32]) -> Vec<[f32; 3]> {
    let mut sum = vec![DVec3::ZERO; positions.len()];
    let mut first_face: Vec<Option<DVec3>> = vec![None; positions.len()];
    for tri in indices.chunks_exact(3) {
        let (ia, ib, ic) = (tri[0] as usize, tri[1] as usize, tri[2] as usize);
        let (Some(&a), Some(&b), Some(&c)) = (positions.get(ia), positions.get(ib), positions.get(ic)) else {
            continue;
        };
        let Some(n) = face_cross(a, b, c) else {
            continue;
        };
        let unit = n / n.length();
        for v in [ia, ib, ic] {
            sum[v] += n;
            if first_face[v].is_none() && unit.is_finite() {
                first_face[v] = Some(unit);
            }
        }
    }
    sum.iter()
        .zip(&first_face)
        .map(|(&s, &first)| {
            let len = s.length();
            let unit = s / len;
            if len > 0.0 && unit.is_finite() {
                to_f32(unit)
            } else {
                to_f32(first.unwrap_or(DVec3::Z))
            }
        })
        .collect()
}

/// A UV sphere with shared vertices and smooth (analytic) normals: one vertex at each pole and
/// `rings - 1` latitude rings of `segments` vertices, `2 * segments * (rings - 1)` triangles, all with
/// material `material`. The poles lie on the Z axis. `segments` is clamped to 3..=4096 and `rings` to
/// 2..=4096.
pub fn uv_sphere(center: [f32; 3], radius: f32, segments: u32, rings: u32, material: u32) -> Mesh {
    // Bounded so that the vertex and index counts fit u32 (4096 x 4096 is 16.8M vertices).
    let segments = segments.clamp(3, 4096);
    let rings = rings.clamp(2, 4096);
    let c = to_f64(center);
    let r = radius as f64;
    let mut vertices = Vec::with_capacity((segments * (rings - 1) + 2) as usize);
    let mut push = |dir: DVec3| {
        vertices.push(Vertex { position: to_f32(c + dir * r), normal: to_f32(dir), material });
    };
    push(DVec3::Z);
    for ring in 1..rings {
        let theta = std::f64::consts::PI * ring as f64 / rings as f64;
        for seg in 0..segments {
            let phi = std::f64::consts::TAU * seg as f64 / segments as f64;
            push(DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()));
        }
    }
    push(DVec3::NEG_Z);

    let north = 0u32;
    let south = segments * (rings - 1) + 1;
    let at = |ring: u32, seg: u32| 1 + (ring - 1) * segments + seg % segments;
    let mut indices = Vec::with_capacity((6 * segments * (rings - 1)) as usize);
    for seg in 0..segments {
        indices.extend([north, at(1, seg), at(1, seg + 1)]);
    }
    for ring in 1..rings - 1 {
        for seg in 0..segments {
            let (a, b) = (at(ring, seg), at(ring, seg + 1));
            let (c, d) = (at(ring + 1, seg), at(ring + 1, seg + 1));
            indices.extend([a, c, d, a, d, b]);
        }
    }
    for seg in 0..segments {
        indices.extend([south, at(rings - 1, seg + 1), at(rings - 1, seg)]);
    }
    Mesh { vertices, indices }
}

/// An axis-aligned cube with 8 shared corner vertices and 12 counter-clockwise triangles, material
/// `material`. Its normals are generated with [`vertex_normals`]: every face is split along the
/// diagonal that joins its two corners of even parity, so each corner meets the same number of
/// triangles on each of its three faces and its normal points exactly along the cube's diagonal,
/// (+-1, +-1, +-1) / sqrt(3).
pub fn cube(center: [f32; 3], half_size: f32, material: u32) -> Mesh {
    let c = to_f64(center);
    let h = half_size as f64;
    // Corner i has x = bit 0, y = bit 1, z = bit 2; even parity: 0, 3, 5, 6.
    let positions: Vec<[f32; 3]> = (0..8u32)
        .map(|i| {
            let s = |bit: u32| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
            to_f32(c + DVec3::new(s(0), s(1), s(2)) * h)
        })
        .collect();
    // Each face as a quad (p0, p1, p2, p3) counter-clockwise seen from outside, starting at an even corner
    // so that the diagonal p0-p2 joins the two even corners.
    const FACES: [[u32; 4]; 6] = [
        [0, 4, 6, 2], // -X
        [3, 7, 5, 1], // +X
        [0, 1, 5, 4], // -Y
        [3, 2, 6, 7], // +Y
        [0, 2, 3, 1], // -Z
        [5, 7, 6, 4], // +Z
    ];
    let mut indices = Vec::with_capacity(36);
    for [p0, p1, p2, p3] in FACES {
        indices.extend([p0, p1, p2, p0, p2, p3]);
    }
    let normals = vertex_normals(&positions, &indices);
    let vertices = positions
        .iter()
        .zip(&normals)
        .map(|(&position, &normal)| Vertex { position, normal, material })
        .collect();
    Mesh { vertices, indices }
}

/// A square in the plane z = center.z, facing +Z: 4 vertices, two counter-clockwise triangles.
pub fn plane(center: [f32; 3], half_size: f32, material: u32) -> Mesh {
    let c = to_f64(center);
    let h = half_size as f64;
    let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
    let vertices = corners
        .iter()
        .map(|&(x, y)| Vertex {
            position: to_f32(c + DVec3::new(x * h, y * h, 0.0)),
            normal: [0.0, 0.0, 1.0],
            material,
        })
        .collect();
    Mesh { vertices, indices: vec![0, 1, 2, 0, 2, 3] }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_past_the_vertices_are_refused() {
        let v = Vertex { position: [0.0; 3], normal: [0.0, 0.0, 1.0], material: 0 };
        let ok = Mesh { vertices: vec![v; 3], indices: vec![0, 1, 2] };
        assert!(ok.check("<scene>").is_ok());
        let bad = Mesh { vertices: vec![v; 3], indices: vec![0, 1, 999_999] };
        let e = bad.check("<scene>").unwrap_err().to_string();
        assert!(e.contains("mesh.indices[2]") && e.contains("999999"), "{e}");
    }

    fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
        (to_f64(a) - to_f64(b)).length()
    }

    fn positions(m: &Mesh) -> Vec<[f32; 3]> {
        m.vertices.iter().map(|v| v.position).collect()
    }

    #[test]
    fn vertex_is_28_bytes_and_pod() {
        assert_eq!(std::mem::size_of::<Vertex>(), 28);
        let v = Vertex { position: [1.0, 2.0, 3.0], normal: [0.0, 0.0, 1.0], material: 7 };
        let bytes: &[u8] = bytemuck::bytes_of(&v);
        assert_eq!(bytes.len(), 28);
        assert_eq!(&bytes[24..28], &7u32.to_le_bytes());
    }

    #[test]
    fn cube_corner_normals_point_along_the_diagonals() {
        let m = cube([1.0, -2.0, 0.5], 0.75, 3);
        assert_eq!(m.vertices.len(), 8);
        assert_eq!(m.triangle_count(), 12);
        let generated = vertex_normals(&positions(&m), &m.indices);
        let k = 1.0 / 3f64.sqrt();
        for (v, n) in m.vertices.iter().zip(&generated) {
            let d = to_f64(v.position) - DVec3::new(1.0, -2.0, 0.5);
            let expected = to_f32(d.signum() * k);
            assert!(dist(*n, expected) < 1e-6, "corner {:?}: {n:?} vs {expected:?}", v.position);
            assert_eq!(v.normal, *n);
            assert_eq!(v.material, 3);
        }
        // Every triangle faces outwards (counter-clockwise seen from outside).
        for t in m.indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|i| m.vertices[t[i] as usize].position);
            let n = to_f64(face_normal(a, b, c).unwrap());
            let centroid = (to_f64(a) + to_f64(b) + to_f64(c)) / 3.0 - DVec3::new(1.0, -2.0, 0.5);
            assert!(n.dot(centroid) > 0.0, "triangle {t:?} faces inwards");
        }
        let (lo, hi) = m.bounds().unwrap();
        assert_eq!(lo, DVec3::new(0.25, -2.75, -0.25));
        assert_eq!(hi, DVec3::new(1.75, -1.25, 1.25));
    }

    #[test]
    fn fine_sphere_normals_are_within_1e_3_of_the_analytic_ones() {
        // The 1e-3: at 512 x 256 the equator-ward bias h^2/4 |cot theta| is below 1e-3 on every
        // ring but the three nearest each pole (where it is h / 4k for ring k), and the poles are exact.
        let (segments, rings) = (512u32, 256u32);
        let m = uv_sphere([0.0; 3], 1.0, segments, rings, 0);
        let generated = vertex_normals(&positions(&m), &m.indices);
        let last = m.vertices.len() - 1;
        let mut worst: f64 = 0.0;
        for (k, (v, n)) in m.vertices.iter().zip(&generated).enumerate() {
            let ring = if k == 0 {
                0
            } else if k == last {
                rings as usize
            } else {
                (k - 1) / segments as usize + 1
            };
            if (1..=3).contains(&ring) || (rings as usize - 3..rings as usize).contains(&ring) {
                continue;
            }
            let e = dist(*n, to_f32(to_f64(v.position)));
            worst = worst.max(e);
        }
        assert!(worst < 1e-3, "worst deviation {worst}");
    }

    #[test]
    fn sphere_generated_normals_match_the_analytic_ones() {
        // Area weighting on a UV sphere is biased towards the equator: at polar angle theta the faces
        // just above a vertex are smaller than those just below, which tilts the sum by about
        // h^2/4 * |cot theta| (h = pi / rings). That is 1e-7 at the equator, 4e-3 at 45 degrees and
        // 2e-2 at the rings next to the poles, so the tolerance follows the bias rather than a flat
        // 1e-3 (which only the three rings at the equator meet at 48x24).
        let (segments, rings) = (48u32, 24u32);
        let c = [0.5f32, -1.0, 2.0];
        let r = 1.5f32;
        let m = uv_sphere(c, r, segments, rings, 1);
        assert_eq!(m.vertices.len() as u32, segments * (rings - 1) + 2);
        assert_eq!(m.triangle_count() as u32, 2 * segments * (rings - 1));
        let generated = vertex_normals(&positions(&m), &m.indices);
        let h = std::f64::consts::PI / rings as f64;
        let last = m.vertices.len() - 1;
        let mut worst_by_ring = vec![0.0f64; rings as usize + 1];
        for (k, (v, n)) in m.vertices.iter().zip(&generated).enumerate() {
            let analytic = (to_f64(v.position) - to_f64(c)) / r as f64;
            assert!((analytic.length() - 1.0).abs() < 1e-6);
            // The stored normals are the analytic ones.
            assert!(dist(v.normal, to_f32(analytic)) < 1e-6);
            let e = dist(*n, to_f32(analytic));
            let ring = if k == 0 {
                0
            } else if k == last {
                rings as usize
            } else {
                (k - 1) / segments as usize + 1
            };
            worst_by_ring[ring] = worst_by_ring[ring].max(e);
            let tol = if ring == 0 || ring == rings as usize {
                // The poles are single shared vertices in a symmetric fan: exactly the axis.
                1e-6
            } else {
                let theta = h * ring as f64;
                1.5 * h * h / 4.0 * (theta.cos() / theta.sin()).abs() + 1e-5
            };
            assert!(
                e < tol,
                "vertex {k} (ring {ring}) at {:?}: generated {n:?}, analytic {analytic}",
                v.position
            );
            assert!(e < 0.025);
            if (11..=13).contains(&ring) {
                assert!(e < 1e-3, "ring {ring}: {e}");
            }
        }
        // Outward triangles.
        for t in m.indices.chunks_exact(3) {
            let [a, b, cc] = [0, 1, 2].map(|i| m.vertices[t[i] as usize].position);
            let n = to_f64(face_normal(a, b, cc).unwrap());
            assert!(n.dot(to_f64(a) - to_f64(c)) > 0.0);
        }
        eprintln!(
            "uv sphere {segments}x{rings}: worst generated-vs-analytic error per ring {:?}",
            worst_by_ring.iter().map(|e| format!("{e:.1e}")).collect::<Vec<_>>()
        );
    }

    #[test]
    fn plane_faces_plus_z() {
        let m = plane([0.0, 0.0, 2.0], 3.0, 0);
        assert_eq!(m.triangle_count(), 2);
        let generated = vertex_normals(&positions(&m), &m.indices);
        for (v, n) in m.vertices.iter().zip(&generated) {
            assert_eq!(*n, [0.0, 0.0, 1.0]);
            assert_eq!(v.normal, [0.0, 0.0, 1.0]);
            assert_eq!(v.position[2], 2.0);
        }
    }

    #[test]
    fn degenerate_triangles_add_nothing_and_fallbacks_apply() {
        let p = vec![
            [0.0, 0.0, 0.0], // 0: one good face (+Z) plus degenerate ones
            [1.0, 0.0, 0.0], // 1
            [0.0, 1.0, 0.0], // 2
            [2.0, 0.0, 0.0], // 3: only in degenerate triangles
            [3.0, 0.0, 0.0], // 4: only in degenerate triangles
            [5.0, 5.0, 5.0], // 5: unreferenced
        ];
        let idx = vec![
            0, 1, 3, // zero area (collinear)
            0, 0, 2, // repeated index
            0, 1, 2, // the good face, normal +Z
            3, 4, 1, // collinear
            4, 4, 4, // all the same
            0, 1, 99, // out of range: ignored
            2, 1, // trailing partial triangle: ignored
        ];
        let n = vertex_normals(&p, &idx);
        assert_eq!(n.len(), 6);
        for v in [0, 1, 2] {
            assert_eq!(n[v], [0.0, 0.0, 1.0], "vertex {v}");
        }
        assert_eq!(n[3], [0.0, 0.0, 1.0]);
        assert_eq!(n[4], [0.0, 0.0, 1.0]);
        assert_eq!(n[5], [0.0, 0.0, 1.0]);
        assert_eq!(face_normal(p[0], p[1], p[3]), None);
        assert_eq!(face_normal(p[0], p[0], p[2]), None);
        assert_eq!(face_normal([0.0; 3], [f32::INFINITY, 0.0, 0.0], [0.0, 1.0, 0.0]), None);

        // A vertex whose good face points along -X with degenerate ones around it: the good face wins,
        // not the (0, 0, 1) fallback.
        let p = vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]];
        let n = vertex_normals(&p, &[0, 1, 3, 0, 1, 2, 3, 3, 0]);
        assert_eq!(n[0], [-1.0, 0.0, 0.0]);
        assert_eq!(n[3], [0.0, 0.0, 1.0], "vertex 3 is only in degenerate triangles");
    }

    #[test]
    fn cancelling_faces_fall_back_to_the_first_face() {
        // The same triangle twice with opposite winding: sums cancel to zero.
        let p = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let n = vertex_normals(&p, &[0, 1, 2, 0, 2, 1]);
        assert_eq!(n, vec![[0.0, 0.0, 1.0]; 3]);
        let n = vertex_normals(&p, &[0, 2, 1, 0, 1, 2]);
        assert_eq!(n, vec![[0.0, 0.0, -1.0]; 3]);
    }

    #[test]
    fn normals_are_area_weighted_not_the_doubled_accumulator() {
        // Vertex 0 is shared by a small face with normal +Z (cross = (0, 0, 2)) and a larger one with
        // normal +X (cross = (8, 0, 0)).
        let p = vec![[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 2.0]];
        let idx = vec![0, 1, 2, 0, 3, 4];
        let n = to_f64(vertex_normals(&p, &idx)[0]);
        let expected = DVec3::new(8.0, 0.0, 2.0).normalize();
        assert!((n - expected).length() < 1e-6, "{n} vs {expected}");

        // The lecture's literal pseudo-code, N[v] += (N[v] + n), for comparison.
        let mut doubled = DVec3::ZERO;
        for t in idx.chunks_exact(3) {
            let f = face_cross(p[t[0] as usize], p[t[1] as usize], p[t[2] as usize]).unwrap();
            doubled = 2.0 * doubled + f; // N += (N + n)
        }
        let doubled = doubled.normalize();
        assert!((doubled - DVec3::new(8.0, 0.0, 4.0).normalize()).length() < 1e-12);
        assert!((n - doubled).length() > 0.1, "the generated normal {n} is the doubled-accumulator one");
        // And the result does not depend on the order the faces come in.
        let swapped = to_f64(vertex_normals(&p, &[0, 3, 4, 0, 1, 2])[0]);
        assert!((swapped - n).length() < 1e-7);
    }

    #[test]
    fn bounds_count_only_the_vertices_triangles_use() {
        let mut m = plane([0.0; 3], 1.0, 0);
        let before = m.bounds().expect("bounds");
        // A vertex no index names, 1e12 away (legal in glTF), and an incomplete index triple.
        m.vertices.push(Vertex { position: [0.0, 0.0, -1e12], normal: [0.0, 0.0, 1.0], material: 0 });
        assert_eq!(m.bounds(), Some(before));
        m.indices.push(m.vertices.len() as u32 - 1);
        assert_eq!(m.bounds(), Some(before));
        let no_triangles = Mesh { vertices: m.vertices.clone(), indices: Vec::new() };
        assert_eq!(no_triangles.bounds(), None);
    }

    #[test]
    fn append_offsets_indices() {
        let mut a = plane([0.0; 3], 1.0, 0);
        let b = cube([0.0; 3], 1.0, 1);
        a.append(b.clone());
        assert_eq!(a.vertices.len(), 12);
        assert_eq!(a.triangle_count(), 14);
        assert_eq!(&a.indices[6..], &b.indices.iter().map(|i| i + 4).collect::<Vec<_>>()[..]);
        let mut empty = Mesh::default();
        assert_eq!(empty.bounds(), None);
        empty.append(b.clone());
        assert_eq!(empty, b);
    }
}
