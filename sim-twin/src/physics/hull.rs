//! A convex hull whose world AABB comes from its cached local box.
//!
//! parry recomputes a convex polyhedron's world AABB from every vertex, twice per step (the
//! swept box of the broad phase): for the four faceted pens and markers of S1 (98 vertices
//! each) that was ~5 % of a physics step. [`BoxedHull`] keeps the hull for every query and
//! contact (it hands parry the same support and polygonal-feature maps, so contacts come
//! from the very same code), and only bounds it by its local AABB transformed to the world,
//! a box at most sqrt(3) times wider that costs eight corners. Wrapping the hull in a
//! one-part compound would give the same AABB but sends its contacts through parry's
//! composite path, which props markers on cup rims (3 of the 14 scripted subtasks failed).
//!
//! It can also hand parry its own support faces ([`BoxedHull::wrap_spreading`]). parry
//! describes a face to the contact clipper by at most four vertices, and for a face with
//! more it takes the first four in order (a TODO in `ConvexPolyhedron::local_support_feature`):
//! a 16-sided prism standing on its cap then rests on a sliver of 3/16 of its rim, off to
//! one side. A spreading hull picks four vertices spread evenly around such a face instead
//! (the largest quadrilateral of a regular polygon), always the same four: turned towards
//! the contact each step, as parry does for its exact cylinder, they kept a rocking bottle
//! rocking. It brings a tilted bottle to rest only together with the solver's
//! stabilization pass (`Station::stabilization_iterations`); without that pass it made
//! S3-1 worse, so the twin spreads only when the pass is on.

use rapier3d::parry::bounding_volume::{Aabb, BoundingSphere};
use rapier3d::parry::mass_properties::MassProperties;
use rapier3d::parry::query::{PointProjection, PointQuery, Ray, RayCast, RayIntersection};
use rapier3d::parry::shape::{
    ConvexPolyhedron, FeatureId, PackedFeatureId, PolygonalFeature, PolygonalFeatureMap, Shape, ShapeType, SubShapeId,
    SupportMap, TypedShape,
};
use rapier3d::prelude::{Pose, Real, SharedShape, Vector};

/// A convex polyhedron bounded by its transformed local AABB (see the module docs).
#[derive(Clone, Debug)]
pub struct BoxedHull {
    hull: ConvexPolyhedron,
    local_aabb: Aabb,
    /// Faces of more than four vertices described by four spread around them (else
    /// parry's first four).
    spreading: bool,
}

impl BoxedHull {
    /// Wraps `hull`.
    pub fn new(hull: ConvexPolyhedron) -> Self {
        let local_aabb = hull.local_aabb();
        BoxedHull { hull, local_aabb, spreading: false }
    }

    /// The hull of `shape` wrapped, or `shape` itself when it is not a convex polyhedron.
    /// Its contacts are parry's own.
    pub fn wrap(shape: SharedShape) -> SharedShape {
        match shape.as_convex_polyhedron() {
            Some(hull) => SharedShape::new(BoxedHull::new(hull.clone())),
            None => shape,
        }
    }

    /// As [`BoxedHull::wrap`], describing a face of more than four vertices by four spread
    /// evenly around it (see the module docs): for a part standing on such a face.
    pub fn wrap_spreading(shape: SharedShape) -> SharedShape {
        match shape.as_convex_polyhedron() {
            Some(hull) => SharedShape::new(BoxedHull { spreading: true, ..BoxedHull::new(hull.clone()) }),
            None => shape,
        }
    }

    /// The wrapped hull.
    pub fn hull(&self) -> &ConvexPolyhedron {
        &self.hull
    }
}

impl RayCast for BoxedHull {
    fn cast_local_ray_and_get_normal(&self, ray: &Ray, max_toi: Real, solid: bool) -> Option<RayIntersection> {
        self.hull.cast_local_ray_and_get_normal(ray, max_toi, solid)
    }
}

impl PointQuery for BoxedHull {
    fn project_local_point(&self, pt: Vector, solid: bool) -> PointProjection {
        self.hull.project_local_point(pt, solid)
    }

    fn project_local_point_and_get_feature(&self, pt: Vector) -> (PointProjection, FeatureId) {
        self.hull.project_local_point_and_get_feature(pt)
    }
}

impl Shape for BoxedHull {
    fn compute_local_aabb(&self) -> Aabb {
        self.local_aabb
    }

    fn compute_local_bounding_sphere(&self) -> BoundingSphere {
        self.hull.local_bounding_sphere()
    }

    fn compute_aabb(&self, position: &Pose) -> Aabb {
        self.local_aabb.transform_by(position)
    }

    fn clone_dyn(&self) -> Box<dyn Shape> {
        Box::new(self.clone())
    }

    fn scale_dyn(&self, scale: Vector, _num_subdivisions: u32) -> Option<Box<dyn Shape>> {
        Some(Box::new(BoxedHull { spreading: self.spreading, ..BoxedHull::new(self.hull.clone().scaled(scale)?) }))
    }

    fn mass_properties(&self, density: Real) -> MassProperties {
        self.hull.mass_properties(density)
    }

    fn is_convex(&self) -> bool {
        true
    }

    fn shape_type(&self) -> ShapeType {
        ShapeType::Custom
    }

    fn as_typed_shape(&self) -> TypedShape<'_> {
        TypedShape::Custom(self)
    }

    fn ccd_thickness(&self) -> Real {
        self.hull.ccd_thickness()
    }

    fn ccd_angular_thickness(&self) -> Real {
        self.hull.ccd_angular_thickness()
    }

    fn as_support_map(&self) -> Option<&dyn SupportMap> {
        Some(&self.hull as &dyn SupportMap)
    }

    fn as_polygonal_feature_map(&self) -> Option<(&dyn PolygonalFeatureMap, Real)> {
        Some((self as &dyn PolygonalFeatureMap, 0.0))
    }

    fn feature_normal_at_point(&self, subshape: SubShapeId, feature: FeatureId, point: Vector) -> Option<Vector> {
        self.hull.feature_normal_at_point(subshape, feature, point)
    }
}

impl SupportMap for BoxedHull {
    fn local_support_point(&self, dir: Vector) -> Vector {
        self.hull.local_support_point(dir)
    }
}

impl BoxedHull {
    /// The face whose normal is closest to `dir` (local frame), as parry picks it.
    fn support_face(&self, dir: Vector) -> usize {
        let faces = self.hull.faces();
        let mut best = 0;
        for (i, f) in faces.iter().enumerate().skip(1) {
            if f.normal.dot(dir) > faces[best].normal.dot(dir) {
                best = i;
            }
        }
        best
    }

    /// Face `fid` as a feature of at most four vertices: all of them when it has four or
    /// fewer, else four spread evenly around it from its first.
    fn face_feature(&self, fid: usize, out: &mut PolygonalFeature) {
        let face = &self.hull.faces()[fid];
        let (start, n) = (face.first_vertex_or_edge as usize, face.num_vertices_or_edges as usize);
        let vertices = &self.hull.vertices_adj_to_face()[start..start + n];
        let edges = &self.hull.edges_adj_to_face()[start..start + n];
        let count = n.min(4);
        for i in 0..count {
            // Evenly spread when there are more than four; in order otherwise.
            let k = if n > 4 { i * n / 4 } else { i };
            out.vertices[i] = self.hull.points()[vertices[k] as usize];
            out.vids[i] = PackedFeatureId::vertex(vertices[k]);
            // The chord to the next chosen vertex is no edge of the hull: it is named after
            // the real edge leaving this vertex, which keeps contact ids stable.
            out.eids[i] = PackedFeatureId::edge(edges[k]);
        }
        out.fid = PackedFeatureId::face(fid as u32);
        out.num_vertices = count;
    }
}

impl PolygonalFeatureMap for BoxedHull {
    fn local_support_feature(&self, dir: Vector, out: &mut PolygonalFeature) {
        if !self.spreading {
            return self.hull.local_support_feature(dir, out);
        }
        self.face_feature(self.support_face(dir), out);
    }

    fn local_support_feature_toward(&self, dir: Vector, hint: Vector, out: &mut PolygonalFeature) {
        if !self.spreading {
            return self.hull.local_support_feature_toward(dir, hint, out);
        }
        // Always the same four: turning them towards the contact each step (as parry does
        // for its exact cylinder) kept a rocking bottle rocking.
        self.local_support_feature(dir, out);
    }

    fn is_convex_polyhedron(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::parry::bounding_volume::BoundingVolume;
    use rapier3d::parry::query::{ContactManifold, DefaultQueryDispatcher, PersistentQueryDispatcher};

    fn pen() -> SharedShape {
        let mut points = Vec::new();
        for k in 0..24 {
            let t = k as Real * std::f32::consts::TAU / 24.0;
            for x in [-0.06, 0.06] {
                points.push(Vector::new(x, 0.009 * t.cos(), 0.009 * t.sin()));
            }
        }
        SharedShape::convex_hull(&points).expect("a prism has a hull")
    }

    #[test]
    fn the_boxed_hull_bounds_the_hull_at_any_pose() {
        let hull = pen();
        let boxed = BoxedHull::wrap(hull.clone());
        assert_eq!(boxed.shape_type(), ShapeType::Custom);
        for k in 0..20 {
            let a = k as Real * 0.37;
            let pose = Pose::from_parts(
                Vector::new(0.1 * a.sin(), -0.2, a),
                rapier3d::math::Rotation::from_scaled_axis(Vector::new(a, 0.5 * a, -0.3)),
            );
            let exact = hull.compute_aabb(&pose);
            let loose = boxed.compute_aabb(&pose);
            assert!(loose.contains(&exact), "{loose:?} must contain {exact:?}");
        }
    }

    #[test]
    fn contacts_are_those_of_the_bare_hull() {
        let (hull, boxed) = (pen(), BoxedHull::wrap(pen()));
        let pad = SharedShape::cuboid(0.01, 0.02, 0.03);
        let dispatcher = DefaultQueryDispatcher;
        for k in 0..10 {
            let pos12 = Pose::from_parts(
                Vector::new(0.0, 0.0, 0.035 + 0.001 * k as Real),
                rapier3d::math::Rotation::from_scaled_axis(Vector::new(0.05 * k as Real, 0.0, 0.1)),
            );
            let mut a: Vec<ContactManifold<(), ()>> = Vec::new();
            let mut b: Vec<ContactManifold<(), ()>> = Vec::new();
            dispatcher.contact_manifolds(&pos12, &*pad, &*hull, 0.01, &mut a, &mut None).unwrap();
            dispatcher.contact_manifolds(&pos12, &*pad, &*boxed, 0.01, &mut b, &mut None).unwrap();
            let points = |m: &[ContactManifold<(), ()>]| -> Vec<(Vector, Real)> {
                m.iter().flat_map(|m| m.points.iter().map(|p| (p.local_p1, p.dist))).collect()
            };
            assert!(!points(&a).is_empty(), "the pad touches the pen at step {k}");
            assert_eq!(points(&a), points(&b));
        }
    }

    #[test]
    fn a_spreading_prism_stands_on_its_whole_cap() {
        // A 16-sided prism (a bottle, 2.8 cm radius) standing 0.2 mm deep in a table.
        let mut points = Vec::new();
        for k in 0..16 {
            let a = k as Real * std::f32::consts::TAU / 16.0;
            for z in [-0.065, 0.065] {
                points.push(Vector::new(0.028 * a.cos(), 0.028 * a.sin(), z));
            }
        }
        let hull = SharedShape::convex_hull(&points).expect("a prism has a hull");
        let table = SharedShape::cuboid(0.45, 0.6, 0.02);
        let pos12 = Pose::from_translation(Vector::new(0.01, 0.02, 0.02 + 0.065 - 0.0002));
        let contact_points = |shape: &SharedShape| -> Vec<Vector> {
            let mut m: Vec<ContactManifold<(), ()>> = Vec::new();
            DefaultQueryDispatcher.contact_manifolds(&pos12, &*table, &**shape, 0.01, &mut m, &mut None).unwrap();
            m.iter().flat_map(|m| m.points.iter().map(|p| p.local_p2)).collect()
        };
        // Around the axis in every direction: the support spans the cap.
        let spans = |p: &[Vector]| {
            [Vector::X, Vector::Y, -Vector::X, -Vector::Y].iter().all(|d| p.iter().any(|q| q.dot(*d) > 0.015))
        };
        assert!(spans(&contact_points(&BoxedHull::wrap_spreading(hull.clone()))));
        // parry's own face, four consecutive vertices of sixteen, is a sliver of the rim.
        assert!(!spans(&contact_points(&BoxedHull::wrap(hull))));
    }
}
