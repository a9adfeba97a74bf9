//! The cycle estimator (paper Algorithm 1, §4.1), reacting incrementally (Fig. 8 and 9).
//!
//! It searches cycles of logical relations closed by geometric relations or observations:
//! the shortest sequence `lseq` of logical relations that have no geometric relation yet,
//! whose end frames a geometric sequence `gseq` (Fixed Positions, Estimated Positions,
//! observations) joins, with at least one step of `gseq` not an estimate. Each found cycle
//! becomes an Estimated Position `lseq.from → lseq.to` evaluated on access from the latest
//! samples. Shortest first, so estimates stay as close to the logical structure as possible.
//!
//! Reactions: a logical relation added or removed is handled locally (only the frames it
//! touches, and the estimates that used it, are searched again); adding an observation or a
//! Fixed Position may refine any estimate (Fig. 9a), so the view's estimates are derived
//! anew; removing one drops the estimates that used it and searches again for their
//! relations (Fig. 9b).

use std::collections::{BTreeSet, HashMap, HashSet, VecDeque};

use nalgebra::{UnitQuaternion, Vector3};

use super::history::Latest;
use super::path::{Hop, shortest_path};
use super::{EstimateId, EstimateInfo, Estimator, Explanation, Step, Unresolved};
use crate::{
    Change, Error, FrameId, Measurement, Model, ObservationId, Pose, RelationId, RelationKind,
    Result, Sample, Twist,
};

#[derive(Clone, Debug)]
struct Estimate {
    from: FrameId,
    to: FrameId,
    lseq: Vec<RelationId>,
    gseq: Vec<(Step, bool)>,
    /// A single logical relation `from → to` whose degrees of freedom the value is projected on.
    project_onto: Option<RelationId>,
}

/// The cycle estimator of one system's view. See the module documentation.
#[derive(Clone, Debug)]
pub struct CycleEstimator {
    system: String,
    estimates: Vec<Option<Estimate>>,
    /// For each relation id: the estimate whose lseq holds it.
    covered_by: Vec<Option<EstimateId>>,
    /// For each frame: the estimates ending there.
    estimates_at: Vec<Vec<EstimateId>>,
    /// For each gseq step: the estimates that use it.
    users: HashMap<Step, Vec<EstimateId>>,
    samples: Latest,
}

impl CycleEstimator {
    /// A cycle estimator for `system`'s view of `model`, with its estimates derived.
    pub fn new(model: &Model, system: &str) -> Self {
        let mut estimator = Self {
            system: system.to_string(),
            estimates: Vec::new(),
            covered_by: Vec::new(),
            estimates_at: Vec::new(),
            users: HashMap::new(),
            samples: Latest::default(),
        };
        estimator.derive_all(model);
        estimator
    }

    fn in_view(&self, model: &Model, id: ObservationId) -> bool {
        model
            .observation(id)
            .is_some_and(|o| o.kind.gives_full_pose() && o.systems.contains(&self.system))
    }

    fn estimate(&self, id: EstimateId) -> Option<&Estimate> {
        self.estimates.get(id.0 as usize).and_then(Option::as_ref)
    }

    fn is_uncovered(&self, model: &Model, id: RelationId) -> bool {
        model
            .relation(id)
            .is_some_and(|r| r.fixed_position().is_none())
            && self
                .covered_by
                .get(id.0 as usize)
                .is_none_or(Option::is_none)
    }

    /// Geometric edges (Fixed and Estimated Positions) at `frame`, plus the view's
    /// observations when `with_observations`.
    fn hops(&self, model: &Model, frame: FrameId, with_observations: bool, out: &mut Vec<Hop>) {
        for &rid in model.relations_at(frame) {
            if let Some(r) = model.relation(rid)
                && r.fixed_position().is_some()
            {
                out.push(Hop {
                    step: Step::Fixed(rid),
                    other: r.other(frame),
                    forward: r.from == frame,
                });
            }
        }
        if let Some(ids) = self.estimates_at.get(frame.0 as usize) {
            for &eid in ids {
                if let Some(e) = self.estimate(eid) {
                    let other = if e.from == frame { e.to } else { e.from };
                    out.push(Hop {
                        step: Step::Estimate(eid),
                        other,
                        forward: e.from == frame,
                    });
                }
            }
        }
        if with_observations {
            for &oid in model.observations_at(frame) {
                if self.in_view(model, oid)
                    && let Some(o) = model.observation(oid)
                {
                    let other = if o.from == frame { o.to } else { o.from };
                    out.push(Hop {
                        step: Step::Observation(oid),
                        other,
                        forward: o.from == frame,
                    });
                }
            }
        }
    }

    /// Drops every estimate and derives them all anew (canonical result of Algorithm 1).
    fn derive_all(&mut self, model: &Model) {
        self.estimates.clear();
        self.covered_by.clear();
        self.estimates_at.clear();
        self.users.clear();
        let seeds: BTreeSet<FrameId> = model
            .relations()
            .filter(|(_, r)| r.fixed_position().is_none())
            .flat_map(|(_, r)| [r.from, r.to])
            .collect();
        let mut components = UnionFind::new(model.frame_count());
        for (_, r) in model
            .relations()
            .filter(|(_, r)| r.fixed_position().is_some())
        {
            components.union(r.from.0 as usize, r.to.0 as usize);
        }
        for (oid, o) in model.observations() {
            if self.in_view(model, oid) {
                components.union(o.from.0 as usize, o.to.0 as usize);
            }
        }
        self.search(model, seeds, Some(&mut components), None);
    }

    /// Algorithm 1 from `seeds`: take the shortest lseqs of uncovered relations through a
    /// seed whose ends a non-trivial gseq joins (among equally short ones, the shortest gseq
    /// first) and make them estimates; repeat from the shortest length while any is found.
    fn search(
        &mut self,
        model: &Model,
        mut seeds: BTreeSet<FrameId>,
        mut components: Option<&mut UnionFind>,
        mut through: Option<RelationId>,
    ) {
        let mut rejected: HashSet<(FrameId, FrameId)> = HashSet::new();
        'rounds: loop {
            let levels = match through.take() {
                Some(rid) => self.lseq_levels_through(model, rid),
                None => self.lseq_levels(model, &seeds),
            };
            for level in levels {
                let mut found = Vec::new();
                for (order, (a, b, lseq)) in level.into_iter().enumerate() {
                    let pair = if a <= b { (a, b) } else { (b, a) };
                    if rejected.contains(&pair) {
                        continue;
                    }
                    if let Some(c) = components.as_deref_mut()
                        && c.find(a.0 as usize) != c.find(b.0 as usize)
                    {
                        continue;
                    }
                    match self.gseq(model, a, b) {
                        Some(g) if Self::non_trivial(&g) => {
                            found.push((g.len(), order, a, b, lseq))
                        }
                        Some(_) => {
                            rejected.insert(pair);
                        }
                        None => {}
                    }
                }
                if found.is_empty() {
                    continue;
                }
                found.sort_by_key(|(len, order, ..)| (*len, *order));
                let mut accepted = false;
                for (_, _, a, b, lseq) in found {
                    if !lseq.iter().all(|r| self.is_uncovered(model, *r)) {
                        continue;
                    }
                    let Some(g) = self.gseq(model, a, b).filter(|g| Self::non_trivial(g)) else {
                        continue;
                    };
                    for &rid in &lseq {
                        if let Some(r) = model.relation(rid) {
                            seeds.insert(r.from);
                            seeds.insert(r.to);
                        }
                    }
                    if let Some(c) = components.as_deref_mut() {
                        c.union(a.0 as usize, b.0 as usize);
                    }
                    self.add_estimate(model, lseq, a, b, g);
                    accepted = true;
                }
                if accepted {
                    continue 'rounds;
                }
            }
            return;
        }
    }

    /// The gseq condition of Algorithm 1: not made of estimates alone.
    fn non_trivial(gseq: &[(Step, bool)]) -> bool {
        gseq.iter().any(|(s, _)| !matches!(s, Step::Estimate(_)))
    }

    fn gseq(&self, model: &Model, a: FrameId, b: FrameId) -> Option<Vec<(Step, bool)>> {
        shortest_path(a, b, |f, out| self.hops(model, f, true, out))
    }

    /// Every path of uncovered relations through `rid` (a relation just added), grouped by
    /// length: a path ending at one end of `rid`, `rid`, and a path from its other end.
    fn lseq_levels_through(
        &self,
        model: &Model,
        rid: RelationId,
    ) -> Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> {
        let Some(r) = model.relation(rid) else {
            return Vec::new();
        };
        let side = |start: FrameId, avoid: FrameId| {
            let mut out = vec![(start, Vec::<RelationId>::new())];
            let mut seen = HashSet::from([start, avoid]);
            let mut i = 0;
            while i < out.len() {
                let (frame, path) = out[i].clone();
                i += 1;
                for &next_rid in model.relations_at(frame) {
                    if next_rid == rid || !self.is_uncovered(model, next_rid) {
                        continue;
                    }
                    let Some(n) = model.relation(next_rid) else {
                        continue;
                    };
                    let next = n.other(frame);
                    if seen.insert(next) {
                        let mut longer = path.clone();
                        longer.push(next_rid);
                        out.push((next, longer));
                    }
                }
            }
            out
        };
        // An end frame without any geometric relation or observation cannot close a cycle.
        let mut hops = Vec::new();
        let mut joinable = |(f, _): &(FrameId, Vec<RelationId>)| {
            hops.clear();
            self.hops(model, *f, true, &mut hops);
            !hops.is_empty()
        };
        let before: Vec<_> = side(r.from, r.to)
            .into_iter()
            .filter(&mut joinable)
            .collect();
        let after: Vec<_> = side(r.to, r.from)
            .into_iter()
            .filter(&mut joinable)
            .collect();
        let mut levels: Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> = Vec::new();
        for (u, to_u) in &before {
            for (v, to_v) in &after {
                if u == v || to_u.iter().any(|x| to_v.contains(x)) {
                    continue;
                }
                let mut lseq: Vec<RelationId> = to_u.iter().rev().copied().collect();
                lseq.push(rid);
                lseq.extend_from_slice(to_v);
                let depth = lseq.len();
                if levels.len() < depth {
                    levels.resize(depth, Vec::new());
                }
                levels[depth - 1].push((*u, *v, lseq));
            }
        }
        for level in &mut levels {
            level.sort_by_key(|(u, v, _)| (*u, *v));
        }
        levels
    }

    /// Every path of uncovered relations starting at a seed, grouped by length.
    fn lseq_levels(
        &self,
        model: &Model,
        seeds: &BTreeSet<FrameId>,
    ) -> Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> {
        let mut levels: Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> = Vec::new();
        for &seed in seeds {
            let mut queue = VecDeque::from([(seed, Vec::<RelationId>::new())]);
            let mut seen = HashSet::from([seed]);
            while let Some((frame, path)) = queue.pop_front() {
                for &rid in model.relations_at(frame) {
                    if !self.is_uncovered(model, rid) {
                        continue;
                    }
                    let Some(r) = model.relation(rid) else {
                        continue;
                    };
                    let next = r.other(frame);
                    if !seen.insert(next) {
                        continue;
                    }
                    let mut longer = path.clone();
                    longer.push(rid);
                    let depth = longer.len();
                    if levels.len() < depth {
                        levels.resize(depth, Vec::new());
                    }
                    levels[depth - 1].push((seed, next, longer.clone()));
                    queue.push_back((next, longer));
                }
            }
        }
        levels
    }

    fn add_estimate(
        &mut self,
        model: &Model,
        lseq: Vec<RelationId>,
        mut from: FrameId,
        mut to: FrameId,
        mut gseq: Vec<(Step, bool)>,
    ) {
        let mut project_onto = None;
        if let [rid] = lseq.as_slice()
            && let Some(r) = model.relation(*rid)
        {
            // Orient a single-relation estimate like its relation.
            if r.from != from {
                std::mem::swap(&mut from, &mut to);
                gseq.reverse();
                for (_, forward) in &mut gseq {
                    *forward = !*forward;
                }
            }
            project_onto = Some(*rid);
        }
        let id = EstimateId(self.estimates.len() as u32);
        for &rid in &lseq {
            let index = rid.0 as usize;
            if self.covered_by.len() <= index {
                self.covered_by
                    .resize(model.relation_capacity().max(index + 1), None);
            }
            self.covered_by[index] = Some(id);
        }
        let frames = model
            .frame_count()
            .max(from.0 as usize + 1)
            .max(to.0 as usize + 1);
        if self.estimates_at.len() < frames {
            self.estimates_at.resize(frames, Vec::new());
        }
        self.estimates_at[from.0 as usize].push(id);
        self.estimates_at[to.0 as usize].push(id);
        for (step, _) in &gseq {
            self.users.entry(*step).or_default().push(id);
        }
        self.estimates.push(Some(Estimate {
            from,
            to,
            lseq,
            gseq,
            project_onto,
        }));
    }

    /// Removes the estimates `ids` and every estimate built on them; returns the frames of
    /// the logical relations they had covered (that still exist).
    fn drop_estimates(&mut self, model: &Model, ids: Vec<EstimateId>) -> BTreeSet<FrameId> {
        let mut stack = ids;
        let mut freed = BTreeSet::new();
        while let Some(id) = stack.pop() {
            let Some(e) = self.estimates.get_mut(id.0 as usize).and_then(Option::take) else {
                continue;
            };
            for rid in &e.lseq {
                if let Some(slot) = self.covered_by.get_mut(rid.0 as usize) {
                    *slot = None;
                }
                if let Some(r) = model.relation(*rid) {
                    freed.insert(r.from);
                    freed.insert(r.to);
                }
            }
            for frame in [e.from, e.to] {
                if let Some(list) = self.estimates_at.get_mut(frame.0 as usize) {
                    list.retain(|x| *x != id);
                }
            }
            for (step, _) in &e.gseq {
                if let Some(list) = self.users.get_mut(step) {
                    list.retain(|x| *x != id);
                }
            }
            if let Some(dependents) = self.users.remove(&Step::Estimate(id)) {
                stack.extend(dependents);
            }
        }
        freed
    }

    fn observation_value(&self, model: &Model, oid: ObservationId) -> Result<(Pose, Twist)> {
        let observation = model.observation(oid).ok_or_else(|| Error::UnknownSensor {
            sensor: format!("#{}", oid.0),
        })?;
        let (latest, previous) = self.samples.get(oid);
        let latest = latest.ok_or_else(|| Error::NoData {
            sensor: observation.sensor.clone(),
            system: self.system.clone(),
        })?;
        let motion = || -> Result<&crate::MotionModel> {
            let rid = model.relation_between(observation.from, observation.to);
            match rid
                .and_then(|rid| model.relation(rid))
                .map(|r| (&r.kind, r.from))
            {
                Some((RelationKind::Dynamic { motion }, parent)) if parent == observation.from => {
                    Ok(motion)
                }
                _ => Err(Error::InvalidMotionModel {
                    what: format!("sensor `{}`", observation.sensor),
                    reason: "its frames are no longer a Dynamic Connection from -> to".to_string(),
                }),
            }
        };
        let pose_of = |sample: &Sample| -> Result<Pose> {
            Ok(match &sample.value {
                Measurement::Pose(p) => *p,
                Measurement::Position(v) => {
                    Pose::from_parts((*v).into(), UnitQuaternion::identity())
                }
                Measurement::State(q) => motion()?.transform(q),
                _ => {
                    return Err(Error::MeasurementMismatch {
                        sensor: observation.sensor.clone(),
                        expected: "full pose, position or state".to_string(),
                    });
                }
            })
        };
        if let (Some(max_age_secs), Some(now)) =
            (observation.max_age_secs, self.samples.newest_secs())
        {
            let age_secs = now - latest.stamp_secs;
            if age_secs > max_age_secs {
                return Err(Error::StaleData {
                    sensor: observation.sensor.clone(),
                    system: self.system.clone(),
                    age_secs,
                    max_age_secs,
                });
            }
        }
        let pose = pose_of(latest)?;
        let twist = match previous {
            Some(prev) if latest.stamp_secs > prev.stamp_secs => {
                let dt = latest.stamp_secs - prev.stamp_secs;
                match (&latest.value, &prev.value) {
                    (Measurement::State(q), Measurement::State(q0)) => {
                        let v: Vec<f64> = q.iter().zip(q0).map(|(a, b)| (a - b) / dt).collect();
                        motion()?.twist(q, &v)
                    }
                    _ => {
                        let before = pose_of(prev)?;
                        let linear = (pose.translation.vector - before.translation.vector) / dt;
                        let angular: Vector3<f64> =
                            (pose.rotation * before.rotation.inverse()).scaled_axis() / dt;
                        Twist::new(linear, angular)
                    }
                }
            }
            _ => Twist::zero(),
        };
        Ok((pose, twist))
    }

    fn step_value(&self, model: &Model, step: Step) -> Result<(Pose, Twist)> {
        match step {
            Step::Fixed(rid) => model
                .relation(rid)
                .and_then(|r| r.fixed_position())
                .map(|p| (*p, Twist::zero()))
                .ok_or_else(|| Error::UnknownRelation {
                    from: format!("#{}", rid.0),
                    to: String::new(),
                }),
            Step::Estimate(eid) => self.estimate_value(model, eid),
            Step::Observation(oid) => self.observation_value(model, oid),
        }
    }

    fn compose(&self, model: &Model, steps: &[(Step, bool)]) -> Result<(Pose, Twist)> {
        let mut pose = Pose::identity();
        let mut twist = Twist::zero();
        for &(step, forward) in steps {
            let (mut p, mut t) = self.step_value(model, step)?;
            if !forward {
                t = t.inverse(&p);
                p = p.inverse();
            }
            twist = twist.compose(&pose, &t, &p);
            pose *= p;
        }
        Ok((pose, twist))
    }

    fn estimate_value(&self, model: &Model, id: EstimateId) -> Result<(Pose, Twist)> {
        let e = self.estimate(id).ok_or_else(|| Error::UnknownRelation {
            from: format!("estimate #{}", id.0),
            to: String::new(),
        })?;
        let (pose, twist) = self.compose(model, &e.gseq)?;
        match e.project_onto.and_then(|rid| model.relation(rid)) {
            // Placements are constant until moved: their estimate has no velocity.
            Some(r) if matches!(r.kind, RelationKind::Placement { .. }) => {
                Ok((r.project(&pose), Twist::zero()))
            }
            Some(r) => Ok((r.project(&pose), twist)),
            None => Ok((pose, twist)),
        }
    }

    fn describe_step(&self, model: &Model, step: Step, forward: bool) -> String {
        let (kind, from, to) = match step {
            Step::Fixed(rid) => model.relation(rid).map_or(("fixed", "?", "?"), |r| {
                ("fixed", model.frame_name(r.from), model.frame_name(r.to))
            }),
            Step::Estimate(eid) => self.estimate(eid).map_or(("estimate", "?", "?"), |e| {
                ("estimate", model.frame_name(e.from), model.frame_name(e.to))
            }),
            Step::Observation(oid) => {
                model
                    .observation(oid)
                    .map_or(("observation", "?", "?"), |o| {
                        (
                            "observation",
                            model.frame_name(o.from),
                            model.frame_name(o.to),
                        )
                    })
            }
        };
        let label = match step {
            Step::Observation(oid) => {
                format!(
                    "{kind} {}",
                    model.observation(oid).map_or("?", |o| o.sensor.as_str())
                )
            }
            _ => kind.to_string(),
        };
        let mark = if forward { "" } else { "~" };
        format!("{mark}{label} {from} -> {to}")
    }

    fn relation_name(model: &Model, rid: RelationId) -> String {
        model.relation(rid).map_or_else(
            || "?".to_string(),
            |r| {
                format!(
                    "{} {} -> {}",
                    r.kind.name(),
                    model.frame_name(r.from),
                    model.frame_name(r.to)
                )
            },
        )
    }

    /// The frames joined to `frame` by geometric relations and the view's observations.
    fn component(&self, model: &Model, frame: FrameId, limit: usize) -> Vec<FrameId> {
        let mut seen = vec![frame];
        let mut visited = HashSet::from([frame]);
        let mut queue = VecDeque::from([frame]);
        let mut hops = Vec::new();
        while let Some(f) = queue.pop_front() {
            hops.clear();
            self.hops(model, f, true, &mut hops);
            for hop in &hops {
                if seen.len() < limit && visited.insert(hop.other) {
                    seen.push(hop.other);
                    queue.push_back(hop.other);
                }
            }
        }
        seen
    }

    fn reason_unresolved(&self, model: &Model, rid: RelationId) -> String {
        let Some(r) = model.relation(rid) else {
            return "removed".to_string();
        };
        let name = |fs: &[FrameId]| {
            let names: Vec<&str> = fs.iter().map(|f| model.frame_name(*f)).collect();
            names.join(", ")
        };
        let a = self.component(model, r.from, 8);
        let b = self.component(model, r.to, 8);
        let partial: Vec<&str> = model
            .observations()
            .filter(|(_, o)| {
                !o.kind.gives_full_pose()
                    && o.systems.contains(&self.system)
                    && [o.from, o.to]
                        .iter()
                        .any(|f| a.contains(f) || b.contains(f))
            })
            .map(|(_, o)| o.sensor.as_str())
            .collect();
        let mut reason = format!(
            "no cycle closes it: no geometric relation or full observation joins `{}` (with [{}]) to `{}` (with [{}]); a pose or position observation between a frame of the first group and one of the second would close a cycle",
            model.frame_name(r.from),
            name(&a),
            model.frame_name(r.to),
            name(&b),
        );
        if !partial.is_empty() {
            reason.push_str(&format!(
                "; the partial observations [{}] here need the UKF estimator",
                partial.join(", ")
            ));
        }
        reason
    }
}

impl Estimator for CycleEstimator {
    fn on_change(&mut self, model: &Model, change: &Change) {
        match change {
            Change::FrameAdded(_) => {}
            Change::RelationAdded(rid) => {
                let Some(r) = model.relation(*rid) else {
                    return;
                };
                if r.fixed_position().is_some() {
                    self.derive_all(model);
                } else {
                    self.search(model, BTreeSet::new(), None, Some(*rid));
                }
            }
            Change::RelationRemoved(rid, _) => {
                let rid = *rid;
                let mut ids: Vec<EstimateId> = self
                    .covered_by
                    .get(rid.0 as usize)
                    .copied()
                    .flatten()
                    .into_iter()
                    .collect();
                ids.extend(
                    self.users
                        .get(&Step::Fixed(rid))
                        .into_iter()
                        .flatten()
                        .copied(),
                );
                let freed = self.drop_estimates(model, ids);
                self.search(model, freed, None, None);
            }
            Change::ObservationAdded(oid) => {
                if self.in_view(model, *oid) {
                    self.derive_all(model);
                }
            }
            Change::ObservationRemoved(oid, _) => {
                let oid = *oid;
                self.samples.clear(oid);
                let ids = self
                    .users
                    .get(&Step::Observation(oid))
                    .cloned()
                    .unwrap_or_default();
                let freed = self.drop_estimates(model, ids);
                self.search(model, freed, None, None);
            }
        }
    }

    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()> {
        let oid = model.observation_of(&sample.sensor)?;
        self.samples.push(oid, sample)
    }

    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)> {
        let path = shortest_path(from, to, |f, out| self.hops(model, f, false, out));
        match path {
            Some(steps) => self.compose(model, &steps),
            None => {
                // Say why when the two ends are a single logical relation without estimate.
                if let Some(rid) = model.relation_between(from, to)
                    && self.is_uncovered(model, rid)
                {
                    return Err(Error::NotEstimable {
                        from: model.frame_name(from).to_string(),
                        to: model.frame_name(to).to_string(),
                        system: self.system.clone(),
                        reason: self.reason_unresolved(model, rid),
                    });
                }
                Err(Error::NotConnected {
                    from: model.frame_name(from).to_string(),
                    to: model.frame_name(to).to_string(),
                    system: self.system.clone(),
                })
            }
        }
    }

    fn estimates(&self, model: &Model) -> Vec<EstimateInfo> {
        self.estimates
            .iter()
            .enumerate()
            .filter_map(|(i, e)| e.as_ref().map(|e| (EstimateId(i as u32), e)))
            .map(|(id, e)| EstimateInfo {
                id,
                from: model.frame_name(e.from).to_string(),
                to: model.frame_name(e.to).to_string(),
                logical: e
                    .lseq
                    .iter()
                    .map(|r| Self::relation_name(model, *r))
                    .collect(),
                geometric: e
                    .gseq
                    .iter()
                    .map(|(s, f)| self.describe_step(model, *s, *f))
                    .collect(),
                relations: e.lseq.clone(),
                fixed: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| {
                        if let Step::Fixed(r) = s {
                            Some(*r)
                        } else {
                            None
                        }
                    })
                    .collect(),
                sensors: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| match s {
                        Step::Observation(o) => model.observation(*o).map(|o| o.sensor.clone()),
                        _ => None,
                    })
                    .collect(),
                uses: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| {
                        if let Step::Estimate(x) = s {
                            Some(*x)
                        } else {
                            None
                        }
                    })
                    .collect(),
            })
            .collect()
    }

    fn explain(&self, model: &Model) -> Explanation {
        let unresolved = model
            .relations()
            .filter(|(rid, _)| self.is_uncovered(model, *rid))
            .map(|(rid, _)| Unresolved {
                relation: Self::relation_name(model, rid),
                reason: self.reason_unresolved(model, rid),
            })
            .collect();
        Explanation {
            system: self.system.clone(),
            estimates: self.estimates(model),
            unresolved,
        }
    }
}

/// Union-find over frame indices, for the connectivity pre-check of a full derivation.
#[derive(Debug)]
struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        if x >= self.parent.len() {
            return x;
        }
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb && ra < self.parent.len() && rb < self.parent.len() {
            self.parent[ra] = rb;
        }
    }
}
