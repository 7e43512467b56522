//! Support-aware collision rectification of a reconstruction (paper appendix, Scene geometry):
//! Parallel Horizontal Rectification between groups (eqs. si-eq:phr_root .. si-eq:phr_update),
//! then the horizontal and vertical cases of Adaptive Intra-group Rectification.

use std::path::Path;

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::bounding_volume::{Aabb, BoundingVolume};
use rapier3d::parry::query;
use rapier3d::prelude::SharedShape;
use serde::Serialize;

use super::manifest::{LoadedManifest, Manifest, SupportRelation};
use crate::error::{Result, TwinError};

/// Overlap tests run on hulls shrunk by this much (m) towards their centroid, so resting
/// contact (touching faces) is not an overlap and a penetration of a few mm is.
pub const OVERLAP_TOLERANCE: f32 = 1.5e-3;
/// Resolution of the displacement searches, m.
const SEARCH_RESOLUTION: f32 = 1e-4;
/// Largest displacement searched, m.
const MAX_DISPLACEMENT: f32 = 1.0;

/// What rectification did.
#[derive(Clone, Debug, Serialize)]
pub struct RectifyReport {
    /// Support-aware groups (member names), root first.
    pub groups: Vec<Vec<String>>,
    /// The root group's first member (the central group, never moved by PHR).
    pub root: String,
    /// Groups moved together in each parallel batch, by first member.
    pub batches: Vec<Vec<String>>,
    /// Overlapping pairs before.
    pub overlaps_before: Vec<(String, String)>,
    /// Overlapping pairs after (empty on success).
    pub overlaps_after: Vec<(String, String)>,
    /// Per object: displacement (m) by each stage.
    pub objects: Vec<ObjectMove>,
}

/// How one object moved.
#[derive(Clone, Debug, Serialize)]
pub struct ObjectMove {
    /// Object name.
    pub name: String,
    /// Vertical shift that put an on-table object on the table top, m.
    pub table_dz: f64,
    /// Horizontal shift by PHR, m (x, y).
    pub phr: [f64; 2],
    /// Shift by AIR, m (x, y, z).
    pub air: [f64; 3],
}

struct World {
    names: Vec<String>,
    hulls: Vec<SharedShape>,
    cores: Vec<SharedShape>,
    poses: Vec<Pose>,
    parent: Vec<Option<usize>>,
}

impl World {
    fn overlap(&self, a: usize, b: usize) -> bool {
        // A boolean GJK test on the shrunk cores: robust where penetration depth (EPA) is not,
        // e.g. for two boxes whose bottom faces are coplanar on the table.
        query::intersection_test(&self.poses[a], self.cores[a].as_ref(), &self.poses[b], self.cores[b].as_ref())
            .is_ok_and(|r| r.intersecting)
    }

    fn overlaps(&self) -> Vec<(String, String)> {
        let n = self.names.len();
        let mut out = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                if self.overlap(a, b) {
                    out.push((self.names[a].clone(), self.names[b].clone()));
                }
            }
        }
        out
    }

    fn aabb(&self, i: usize) -> Aabb {
        self.hulls[i].compute_aabb(&self.poses[i])
    }

    fn descendants(&self, i: usize) -> Vec<usize> {
        let mut out = vec![i];
        let mut k = 0;
        while k < out.len() {
            let cur = out[k];
            out.extend((0..self.names.len()).filter(|j| self.parent[*j] == Some(cur)));
            k += 1;
        }
        out
    }

    fn shift(&mut self, members: &[usize], by: Vector) {
        for m in members {
            self.poses[*m].translation += by;
        }
    }

    /// Smallest `delta >= 0` such that `movers` shifted by `delta * dir` overlap none of `others`.
    fn min_shift(&mut self, movers: &[usize], others: &[usize], dir: Vector) -> Option<f32> {
        let clear = |w: &World| !movers.iter().any(|m| others.iter().any(|o| w.overlap(*m, *o)));
        if clear(self) {
            return Some(0.0);
        }
        // March out in coarse steps, then bisect the last step.
        let step = 0.005;
        let mut hi = 0.0;
        let mut found = false;
        while hi < MAX_DISPLACEMENT {
            hi += step;
            self.shift(movers, dir * hi);
            let ok = clear(self);
            self.shift(movers, -dir * hi);
            if ok {
                found = true;
                break;
            }
        }
        if !found {
            return None;
        }
        let mut lo = hi - step;
        while hi - lo > SEARCH_RESOLUTION {
            let mid = 0.5 * (lo + hi);
            self.shift(movers, dir * mid);
            let ok = clear(self);
            self.shift(movers, -dir * mid);
            if ok { hi = mid } else { lo = mid }
        }
        Some(hi)
    }
}

fn planar(v: Vector) -> Vector {
    Vector::new(v.x, v.y, 0.0)
}

impl World {
    /// The manifest's objects: convex hulls of their meshes, the cores the overlap test
    /// uses ([`OVERLAP_TOLERANCE`] in from the hull), poses and support parents.
    fn of(loaded: &LoadedManifest) -> Result<World> {
        let m = &loaded.manifest;
        let index = |name: &str| m.objects.iter().position(|o| o.name == name);
        let mut hulls = Vec::new();
        let mut cores = Vec::new();
        for (o, v) in m.objects.iter().zip(&loaded.vertices) {
            let points: Vec<Vector> = v.iter().map(|p| Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();
            let centroid = points.iter().copied().sum::<Vector>() / points.len() as f32;
            let shrunk: Vec<Vector> = points
                .iter()
                .map(|p| {
                    let d = *p - centroid;
                    let len = d.length();
                    if len > OVERLAP_TOLERANCE { *p - d / len * OVERLAP_TOLERANCE } else { centroid }
                })
                .collect();
            let degenerate = || {
                TwinError::invalid(
                    &loaded.path,
                    format!("objects.{}.mesh", o.name),
                    "the mesh is flat or degenerate (no convex hull)",
                )
            };
            hulls.push(SharedShape::convex_hull(&points).ok_or_else(degenerate)?);
            cores.push(SharedShape::convex_hull(&shrunk).ok_or_else(degenerate)?);
        }
        let poses = m
            .objects
            .iter()
            .map(|o| {
                let p = o.pose.xyz;
                Pose::from_parts(
                    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32),
                    Rotation::from_rotation_z(o.pose.yaw as f32),
                )
            })
            .collect();
        let parent = m.objects.iter().map(|o| o.relation.parent().and_then(index)).collect();
        Ok(World { names: m.objects.iter().map(|o| o.name.clone()).collect(), hulls, cores, poses, parent })
    }

    /// Step 0: on-table objects rest on the table top (z = 0), neither sunk nor floating,
    /// with what they carry. Returns each object's vertical move, m.
    fn onto_table(&mut self, m: &Manifest) -> Vec<f32> {
        let mut table_dz = vec![0.0f32; self.names.len()];
        for (i, dz_out) in table_dz.iter_mut().enumerate() {
            if m.objects[i].relation == SupportRelation::OnTable {
                let dz = -self.aabb(i).mins.z;
                let family = self.descendants(i);
                self.shift(&family, Vector::new(0.0, 0.0, dz));
                *dz_out = dz;
            }
        }
        table_dz
    }

    /// Parallel Horizontal Rectification (eqs. phr_shift, phr_batch, phr_update): the
    /// groups in order of distance from the root group, each shifted outward by its
    /// least clearing shift; shifts whose sweeps are disjoint go in one batch. Returns
    /// the batches' group names.
    fn phr(&mut self, groups: &[Vec<usize>], root: usize, path: &Path) -> Result<Vec<Vec<String>>> {
        let centers: Vec<Vector> = groups
            .iter()
            .map(|g| planar(g.iter().map(|i| self.poses[*i].translation).sum::<Vector>() / g.len() as f32))
            .collect();
        let direction = |k: usize| -> Vector {
            let d = centers[k] - centers[root];
            if d.length() > 1e-6 {
                d.normalize()
            } else {
                // Degenerate (same centre as the root): a fixed direction per group.
                let a = k as f32 * 2.399_963;
                Vector::new(a.cos(), a.sin(), 0.0)
            }
        };
        let mut settled: Vec<usize> = groups[root].clone();
        let mut unresolved: Vec<usize> = (0..groups.len()).filter(|k| *k != root).collect();
        unresolved
            .sort_by(|a, b| (centers[*a] - centers[root]).length().total_cmp(&(centers[*b] - centers[root]).length()));
        let mut batches = Vec::new();
        while !unresolved.is_empty() {
            let mut proposals = Vec::new();
            for k in &unresolved {
                let dir = direction(*k);
                let delta = self.min_shift(&groups[*k], &settled, dir).ok_or_else(|| {
                    TwinError::invalid(
                        path,
                        format!("objects.{}", self.names[groups[*k][0]]),
                        "no horizontal shift within 1 m clears it",
                    )
                })?;
                proposals.push((*k, dir * delta));
            }
            let mut batch: Vec<(usize, Vector, Aabb)> = Vec::new();
            for (k, shift) in &proposals {
                let mut sweep = groups[*k]
                    .iter()
                    .map(|i| self.aabb(*i))
                    .reduce(|a, b| a.merged(&b))
                    .unwrap_or(self.aabb(groups[*k][0]));
                let mut moved = sweep;
                moved.mins += *shift;
                moved.maxs += *shift;
                sweep.merge(&moved);
                if batch.iter().all(|(_, _, other)| !sweep.intersects(other)) {
                    batch.push((*k, *shift, sweep));
                }
            }
            for (k, shift, _) in &batch {
                self.shift(&groups[*k], *shift);
                settled.extend(&groups[*k]);
            }
            unresolved.retain(|k| !batch.iter().any(|(b, _, _)| b == k));
            batches.push(batch.iter().map(|(k, _, _)| self.names[groups[*k][0]].clone()).collect());
        }
        Ok(batches)
    }

    /// Adaptive Intra-group Rectification: inside a group, a member overlapping its
    /// support or container moves up; siblings on one support that overlap are separated
    /// horizontally. At most 20 passes, until nothing moves.
    fn air(&mut self) {
        for _pass in 0..20 {
            let mut changed = false;
            for i in 0..self.names.len() {
                let Some(p) = self.parent[i] else { continue };
                let family = self.descendants(i);
                if self.overlap(i, p)
                    && let Some(dz) = self.min_shift(&family, &[p], Vector::Z)
                {
                    self.shift(&family, Vector::Z * dz);
                    changed = true;
                }
                for s in 0..i {
                    if self.parent[s] == Some(p) && self.overlap(i, s) {
                        let away = planar(self.poses[i].translation - self.poses[s].translation);
                        let dir = if away.length() > 1e-6 { away.normalize() } else { Vector::X };
                        if let Some(d) = self.min_shift(&family, &[s], dir) {
                            self.shift(&family, dir * d);
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }
}

/// Eq. phr_root: the group whose planar centre minimises the summed distance to the
/// other groups' centres.
fn root_group(w: &World, groups: &[Vec<usize>]) -> usize {
    let centers: Vec<Vector> = groups
        .iter()
        .map(|g| planar(g.iter().map(|i| w.poses[*i].translation).sum::<Vector>() / g.len() as f32))
        .collect();
    let cost = |k: usize| (0..groups.len()).map(|j| (centers[k] - centers[j]).length()).sum::<f32>();
    (0..groups.len()).min_by(|a, b| cost(*a).total_cmp(&cost(*b))).unwrap_or(0)
}

/// Rectifies a loaded manifest; returns the rectified manifest and what was done.
pub fn rectify(loaded: &LoadedManifest) -> Result<(Manifest, RectifyReport)> {
    let m = &loaded.manifest;
    let mut w = World::of(loaded)?;
    let n = w.names.len();
    let overlaps_before = w.overlaps();
    let table_dz = w.onto_table(m);
    // Support-aware groups: each on-table object with everything it supports or contains.
    let roots: Vec<usize> = (0..n).filter(|i| w.parent[*i].is_none()).collect();
    let groups: Vec<Vec<usize>> = roots.iter().map(|r| w.descendants(*r)).collect();
    let root = root_group(&w, &groups);
    let before_phr: Vec<Vector> = w.poses.iter().map(|p| p.translation).collect();
    let batches = w.phr(&groups, root, &loaded.path)?;
    let after_phr: Vec<Vector> = w.poses.iter().map(|p| p.translation).collect();
    w.air();
    let overlaps_after = w.overlaps();
    let mut out = m.clone();
    let mut objects = Vec::new();
    for i in 0..n {
        let t = w.poses[i].translation;
        out.objects[i].pose.xyz = [t.x as f64, t.y as f64, t.z as f64];
        let phr = after_phr[i] - before_phr[i];
        let air = t - after_phr[i];
        objects.push(ObjectMove {
            name: w.names[i].clone(),
            table_dz: table_dz[i] as f64,
            phr: [phr.x as f64, phr.y as f64],
            air: [air.x as f64, air.y as f64, air.z as f64],
        });
    }
    let mut ordered_groups = vec![groups[root].clone()];
    ordered_groups.extend((0..groups.len()).filter(|k| *k != root).map(|k| groups[k].clone()));
    let report = RectifyReport {
        groups: ordered_groups.iter().map(|g| g.iter().map(|i| w.names[*i].clone()).collect()).collect(),
        root: w.names[groups[root][0]].clone(),
        batches,
        overlaps_before,
        overlaps_after,
        objects,
    };
    Ok((out, report))
}
