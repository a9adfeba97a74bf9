//! What the UKF of one view estimates, derived from the model and the view's observations
//! alone (paper Alg. 2 lines 11–33 and the partitioning of p. 8):
//!
//! - a Dynamic Connection whose full pose or state a sensor of the view reports directly
//!   (odometry on Start Position → youBot, joint encoders) takes its value from that sensor,
//!   as the cycle estimator does: it is a *sensor-given* relation, no state variables;
//! - every other logical relation without a Fixed Position gives state variables;
//! - every other observation of the view is a measurement whose expected value is composed
//!   along the shortest path of logical relations between its frames;
//! - state relations that share an observation's path share a filter (union-find), and so
//!   do all state relations of a logical loop (paper §4.3: "all elements of each circle
//!   existing in the world model are in the same partition"; the loops are the biconnected
//!   components of the logical graph, a function of the model alone, so the partition does
//!   not depend on the order of changes); the rest are independent filters.

use std::collections::{BTreeMap, HashMap, VecDeque};

use crate::{FrameId, Model, ObservationId, ObservationKind, RelationId, RelationKind};

/// A path of logical relations, each with whether it is followed `from → to`.
pub(crate) type RelationPath = Vec<(RelationId, bool)>;

/// One filter's structure: its state relations and the observations that feed it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct BlockSpec {
    /// State relations, by id.
    pub relations: Vec<RelationId>,
    /// Measurement observations with their paths, by id.
    pub observations: Vec<(ObservationId, RelationPath)>,
}

/// What an observation of the view is to the UKF.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum ObservationRole {
    /// It gives the value of this Dynamic Connection directly.
    StandsIn(RelationId),
    /// A measurement of filter block `usize`.
    Measures(usize),
    /// Every relation on its path is known: nothing to estimate from it.
    NothingToEstimate,
    /// No path of logical relations joins its frames.
    NotConnected,
    /// A state observation that does not fit a Dynamic Connection `from → to`.
    NotAState,
}

/// The derived structure of one view.
#[derive(Clone, Debug, Default)]
pub(crate) struct Layout {
    /// Sensor-given relations and the observation that gives each.
    pub stand_in: HashMap<RelationId, ObservationId>,
    /// The filter blocks, ordered by their smallest relation id.
    pub blocks: Vec<BlockSpec>,
    /// The block of each state relation.
    pub block_of: HashMap<RelationId, usize>,
    /// The role of each observation of the view.
    pub roles: BTreeMap<ObservationId, ObservationRole>,
}

/// The fewest-relations path from `a` to `b` over the logical graph (breadth first, in the
/// model's order of relations at each frame: deterministic).
pub(crate) fn logical_path(model: &Model, a: FrameId, b: FrameId) -> Option<RelationPath> {
    logical_path_over(model, a, b, |_| true)
}

/// [`logical_path`] over the relations `allowed` accepts only.
pub(crate) fn logical_path_over(
    model: &Model,
    a: FrameId,
    b: FrameId,
    allowed: impl Fn(RelationId) -> bool,
) -> Option<RelationPath> {
    if a == b {
        return Some(Vec::new());
    }
    // How each frame was reached, by frame id (a dense table: frame ids are small, and a
    // hash map of them dominated the UKF's layout of a 100-robot view).
    let mut came: LogicalTree = vec![None; model.frame_count()];
    let index = |f: FrameId| f.0 as usize;
    let mut queue = VecDeque::from([a]);
    while let Some(f) = queue.pop_front() {
        for &rid in model.relations_at(f) {
            let Some(r) = model.relation(rid) else {
                continue;
            };
            if !allowed(rid) {
                continue;
            }
            let next = r.other(f);
            let Some(slot) = came.get_mut(index(next)) else {
                continue;
            };
            if next == a || slot.is_some() {
                continue;
            }
            *slot = Some((f, rid, r.from == f));
            if next == b {
                return path_in_tree(&came, a, b);
            }
            queue.push_back(next);
        }
    }
    None
}

/// How breadth-first search from one frame reached every frame it reaches: per frame id,
/// the frame before it, the relation and whether it is followed `from → to`.
pub(crate) type LogicalTree = Vec<Option<(FrameId, RelationId, bool)>>;

/// The whole breadth-first tree of [`logical_path`] from `a`: the search that stops at `b`
/// discovers the frames in the same order and gives each the same predecessor, so the path
/// to any `b` read from the tree ([`path_in_tree`]) is the one [`logical_path`] finds. One
/// tree serves every observation from the same frame (a Vicon's many markers).
pub(crate) fn logical_tree(model: &Model, a: FrameId) -> LogicalTree {
    let mut came: LogicalTree = vec![None; model.frame_count()];
    let mut queue = VecDeque::from([a]);
    while let Some(f) = queue.pop_front() {
        for &rid in model.relations_at(f) {
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let next = r.other(f);
            let Some(slot) = came.get_mut(next.0 as usize) else {
                continue;
            };
            if next == a || slot.is_some() {
                continue;
            }
            *slot = Some((f, rid, r.from == f));
            queue.push_back(next);
        }
    }
    came
}

/// The path `a → b` in `a`'s tree ([`logical_tree`]); `None` when the tree does not reach `b`.
pub(crate) fn path_in_tree(tree: &LogicalTree, a: FrameId, b: FrameId) -> Option<RelationPath> {
    if a == b {
        return Some(Vec::new());
    }
    let mut path = Vec::new();
    let mut cur = b;
    loop {
        let (prev, rid, forward) = (*tree.get(cur.0 as usize)?)?;
        path.push((rid, forward));
        if prev == a {
            break;
        }
        cur = prev;
    }
    path.reverse();
    Some(path)
}

/// The logical loops of the model: the relations of each biconnected component of the
/// logical graph with more than one relation (two relations lie on a common simple cycle
/// exactly when they are in one such component). Tarjan's edge-stack algorithm, iterative.
pub(crate) fn loops(model: &Model) -> Vec<Vec<RelationId>> {
    let mut disc: HashMap<FrameId, usize> = HashMap::new();
    let mut low: HashMap<FrameId, usize> = HashMap::new();
    let mut edges: Vec<RelationId> = Vec::new();
    let mut out = Vec::new();
    let roots: Vec<FrameId> = model.relations().map(|(_, r)| r.from).collect();
    for root in roots {
        if disc.contains_key(&root) {
            continue;
        }
        let mut time = disc.len();
        disc.insert(root, time);
        low.insert(root, time);
        time += 1;
        // (frame, the tree relation it was reached by, next index into its relations)
        let mut stack: Vec<(FrameId, Option<RelationId>, usize)> = vec![(root, None, 0)];
        while let Some(top) = stack.last_mut() {
            let (f, via, i) = *top;
            let at = model.relations_at(f);
            if let Some(&rid) = at.get(i) {
                top.2 += 1;
                if Some(rid) == via {
                    continue;
                }
                let Some(r) = model.relation(rid) else {
                    continue;
                };
                let next = r.other(f);
                let disc_f = disc.get(&f).copied().unwrap_or(0);
                match disc.get(&next).copied() {
                    None => {
                        edges.push(rid);
                        disc.insert(next, time);
                        low.insert(next, time);
                        time += 1;
                        stack.push((next, Some(rid), 0));
                    }
                    // A back edge to an ancestor (seen again from the ancestor: skipped).
                    Some(d) if d < disc_f => {
                        edges.push(rid);
                        if let Some(l) = low.get_mut(&f) {
                            *l = (*l).min(d);
                        }
                    }
                    Some(_) => {}
                }
            } else {
                stack.pop();
                let Some(&(parent, ..)) = stack.last() else {
                    continue;
                };
                let low_f = low.get(&f).copied().unwrap_or(0);
                if let Some(l) = low.get_mut(&parent) {
                    *l = (*l).min(low_f);
                }
                if low_f >= disc.get(&parent).copied().unwrap_or(0) {
                    let mut component = Vec::new();
                    while let Some(e) = edges.pop() {
                        component.push(e);
                        if Some(e) == via {
                            break;
                        }
                    }
                    if component.len() > 1 {
                        component.sort_unstable();
                        out.push(component);
                    }
                }
            }
        }
    }
    out
}

fn union(parent: &mut HashMap<RelationId, RelationId>, a: RelationId, b: RelationId) {
    let (a, b) = (find(parent, a), find(parent, b));
    if a != b {
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        parent.insert(hi, lo);
    }
}

fn find(parent: &mut HashMap<RelationId, RelationId>, x: RelationId) -> RelationId {
    let mut root = x;
    while let Some(&p) = parent.get(&root) {
        if p == root {
            break;
        }
        root = p;
    }
    let mut cur = x;
    while let Some(&p) = parent.get(&cur) {
        if p == root {
            break;
        }
        parent.insert(cur, root);
        cur = p;
    }
    root
}

impl Layout {
    /// Derives the layout of `system`'s view of `model`.
    pub(crate) fn derive(model: &Model, system: &str) -> Layout {
        let view: Vec<ObservationId> = model
            .observations()
            .filter(|(_, o)| o.systems.iter().any(|s| s == system))
            .map(|(id, _)| id)
            .collect();
        let mut layout = Layout::default();
        // Sensor-given Dynamic Connections (lowest observation id first).
        for &oid in &view {
            let Some(o) = model.observation(oid) else {
                continue;
            };
            if !matches!(o.kind, ObservationKind::Pose | ObservationKind::State) {
                continue;
            }
            let Some(rid) = model.relation_between(o.from, o.to) else {
                continue;
            };
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let fits = match (&r.kind, o.kind) {
                (RelationKind::Dynamic { .. }, ObservationKind::Pose) => true,
                (RelationKind::Dynamic { .. }, ObservationKind::State) => r.from == o.from,
                _ => false,
            };
            if fits && !layout.stand_in.contains_key(&rid) {
                layout.stand_in.insert(rid, oid);
                layout.roles.insert(oid, ObservationRole::StandsIn(rid));
            }
        }
        let is_state = |rid: RelationId, layout: &Layout| {
            model
                .relation(rid)
                .is_some_and(|r| r.fixed_position().is_none())
                && !layout.stand_in.contains_key(&rid)
        };
        let state: Vec<RelationId> = model
            .relations()
            .map(|(rid, _)| rid)
            .filter(|rid| is_state(*rid, &layout))
            .collect();
        let mut parent: HashMap<RelationId, RelationId> = state.iter().map(|r| (*r, *r)).collect();
        let mut measured: Vec<(ObservationId, RelationPath, Vec<RelationId>)> = Vec::new();
        // One breadth-first tree per frame observations start from.
        let mut trees: HashMap<FrameId, LogicalTree> = HashMap::new();
        for &oid in &view {
            if layout.roles.contains_key(&oid) {
                continue;
            }
            let Some(o) = model.observation(oid) else {
                continue;
            };
            let (path, deps) = if o.kind == ObservationKind::State {
                // The state of the Dynamic Connection between its frames.
                let rid = model.relation_between(o.from, o.to);
                match rid.and_then(|rid| model.relation(rid).map(|r| (rid, r))) {
                    Some((rid, r))
                        if r.from == o.from && matches!(r.kind, RelationKind::Dynamic { .. }) =>
                    {
                        let deps = if is_state(rid, &layout) {
                            vec![rid]
                        } else {
                            Vec::new()
                        };
                        (vec![(rid, true)], deps)
                    }
                    _ => {
                        layout.roles.insert(oid, ObservationRole::NotAState);
                        continue;
                    }
                }
            } else {
                let tree = trees
                    .entry(o.from)
                    .or_insert_with(|| logical_tree(model, o.from));
                let Some(path) = path_in_tree(tree, o.from, o.to) else {
                    layout.roles.insert(oid, ObservationRole::NotConnected);
                    continue;
                };
                let deps: Vec<RelationId> = path
                    .iter()
                    .map(|(rid, _)| *rid)
                    .filter(|rid| is_state(*rid, &layout))
                    .collect();
                (path, deps)
            };
            if deps.is_empty() {
                layout.roles.insert(oid, ObservationRole::NothingToEstimate);
                continue;
            }
            for pair in deps.windows(2) {
                union(&mut parent, pair[0], pair[1]);
            }
            measured.push((oid, path, deps));
        }
        // Every state relation of a logical loop in one filter.
        for component in loops(model) {
            let members: Vec<RelationId> = component
                .into_iter()
                .filter(|r| parent.contains_key(r))
                .collect();
            for pair in members.windows(2) {
                union(&mut parent, pair[0], pair[1]);
            }
        }
        // Blocks in the order of their smallest relation id (state is sorted by id).
        let mut block_of_root: HashMap<RelationId, usize> = HashMap::new();
        for &rid in &state {
            let root = find(&mut parent, rid);
            let index = *block_of_root.entry(root).or_insert_with(|| {
                layout.blocks.push(BlockSpec {
                    relations: Vec::new(),
                    observations: Vec::new(),
                });
                layout.blocks.len() - 1
            });
            layout.blocks[index].relations.push(rid);
            layout.block_of.insert(rid, index);
        }
        for (oid, path, deps) in measured {
            if let Some(&index) = deps.first().and_then(|d| layout.block_of.get(d)) {
                layout.blocks[index].observations.push((oid, path));
                layout.roles.insert(oid, ObservationRole::Measures(index));
            }
        }
        layout
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests
mod tests {
    use super::*;

    #[test]
    fn a_tree_gives_the_paths_the_search_gives_between_every_two_frames() {
        // The handover's model (25 frames, two robots, arm chains), with a loop added (a
        // grasp: Gripper A -> Baton beside Origin -> Baton) and an isolated frame.
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml");
        let mut model = crate::load_model_file(&path).unwrap();
        model
            .add_relation(
                "Gripper A",
                "Baton",
                RelationKind::Placement {
                    dof: crate::PlacementDof::Full,
                    prior: None,
                },
            )
            .unwrap();
        model.add_frame("Alone").unwrap();
        let frames: Vec<FrameId> = (0..model.frame_count() as u32).map(FrameId).collect();
        let mut compared = 0;
        for &a in &frames {
            let tree = logical_tree(&model, a);
            for &b in &frames {
                assert_eq!(
                    path_in_tree(&tree, a, b),
                    logical_path(&model, a, b),
                    "{} -> {}",
                    model.frame_name(a),
                    model.frame_name(b)
                );
                compared += 1;
            }
        }
        assert_eq!(compared, 26 * 26);
        // By hand: Origin -> Gripper A through the grasp, Origin -> Baton -> Gripper A, two
        // relations (through the robot: Start Position, base, four joints, seven).
        let (origin, gripper) = (
            model.frame("Origin").unwrap(),
            model.frame("Gripper A").unwrap(),
        );
        assert_eq!(logical_path(&model, origin, gripper).unwrap().len(), 2);
        let alone = model.frame("Alone").unwrap();
        assert_eq!(
            path_in_tree(&logical_tree(&model, origin), origin, alone),
            None
        );
    }
}
