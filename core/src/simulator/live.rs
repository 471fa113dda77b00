//! Live changes, for an interactive caller (the browser demo). Each takes effect from the next
//! period on: the samples already recorded keep the scene they were audited with.

use super::*;

impl Simulation {
    /// The person's commands `(δ̇, ȧ)` for the coming periods, with the
    /// [`ReferenceSpec::Driver`] reference (`0` lets a control return toward rest), or the held
    /// rate of [`ReferenceSpec::Held`]. Not finite, or another reference: an error, and nothing
    /// changes.
    pub fn drive(&mut self, command: [f64; 2]) -> Result<(), SimError> {
        if command.iter().any(|c| !c.is_finite()) {
            return Err(SimError::Config(format!(
                "driver command {command:?}: must be finite"
            )));
        }
        match &mut self.reference {
            SimReference::Driver(r) => {
                r.command = command;
                Ok(())
            }
            _ => Err(SimError::Config(
                "drive: the episode's reference is neither the driver's nor a held one".into(),
            )),
        }
    }

    /// The dCBF gain `ϑp` of the filter from now on: `Some(v)` fixes it (`v > 0`, finite),
    /// replacing a policy head's; `None` gives it back to the head (a policy with one), else to
    /// the case study's. A bad value is an error, and nothing changes.
    pub fn set_theta_p(&mut self, theta_p: Option<f64>) -> Result<(), SimError> {
        if let Some(v) = theta_p {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::Config(format!(
                    "theta_p = {v}: must be a finite number > 0"
                )));
            }
        }
        match &mut self.reference {
            SimReference::Policy(p) => p.fixed_theta_p = theta_p,
            _ => self.filter.params.theta_p = theta_p.unwrap_or(self.cfg.case.theta_p),
        }
        Ok(())
    }

    /// The class-K gains `(p1, p2)` of the filter's chains from now on (each finite and `> 0`).
    /// The guarantee's start set depends on them: a caller that changes them mid-episode leaves
    /// it (the page restarts its round). A bad value is an error, and nothing changes.
    pub fn set_gains(&mut self, p: [f64; 2]) -> Result<(), SimError> {
        if p.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(SimError::Config(format!(
                "gains p = {p:?}: must be finite numbers > 0"
            )));
        }
        self.filter.params.p = p.to_vec();
        Ok(())
    }

    /// The filter's class-K gains `(p1, p2)` and `ϑp` as last used.
    pub fn gains(&self) -> ([f64; 2], f64) {
        let p = &self.filter.params.p;
        (
            [
                p.first().copied().unwrap_or(0.0),
                p.get(1).copied().unwrap_or(0.0),
            ],
            self.filter.params.theta_p,
        )
    }

    /// Casts the LiDAR for the coming period now, if it has not been cast yet (otherwise
    /// [`Self::advance`] does it). The scan and its noise draws are the same either way, so
    /// calling this changes nothing but when [`Self::scan`] shows the new period's scan.
    pub fn sense(&mut self) -> Result<(), SimError> {
        if self.observed {
            Ok(())
        } else {
            self.observe()
        }
    }

    /// Moves obstacle `index` so that its centre is at `(x, y)` at time `t`, keeping its
    /// velocity; its disk moves with it and the LiDAR is cast again at the current state.
    pub fn move_obstacle(&mut self, index: usize, t: f64, x: f64, y: f64) -> Result<(), SimError> {
        let o = self.obstacle_mut(index, &[("t", t), ("x", x), ("y", y)])?;
        o.x0 = x - o.vx * t;
        o.y0 = y - o.vy * t;
        self.scene_changed()
    }

    /// Sets obstacle `index`'s speed along +x to `v` (m/s), keeping its centre at time `t`
    /// where it is.
    pub fn set_obstacle_speed(&mut self, index: usize, t: f64, v: f64) -> Result<(), SimError> {
        let o = self.obstacle_mut(index, &[("t", t), ("v", v)])?;
        let (cx, _) = o.centre_at(t);
        o.vx = v;
        o.x0 = cx - v * t;
        self.scene_changed()
    }

    /// Sets the LiDAR noise level `q` (checked like [`LidarConfig::noise`]) and casts the LiDAR
    /// again with it.
    pub fn set_noise(&mut self, noise: f64) -> Result<(), SimError> {
        let lidar = Lidar::new(LidarConfig {
            noise,
            ..self.cfg.lidar.clone()
        })?;
        self.cfg.lidar.noise = noise;
        self.lidar = lidar;
        self.observe()
    }

    /// Integrates the coming periods with `method` instead.
    pub fn set_method(&mut self, method: Method) -> Result<(), SimError> {
        let integrator = self
            .cfg
            .safety
            .integrator(method)
            .map_err(EpisodeError::from)?;
        self.stepper.set_integrator(integrator);
        self.cfg.method = method;
        Ok(())
    }

    fn obstacle_mut(
        &mut self,
        index: usize,
        values: &[(&str, f64)],
    ) -> Result<&mut Obstacle, SimError> {
        if let Some((name, v)) = values.iter().find(|(_, v)| !v.is_finite()) {
            return Err(SimError::Config(format!(
                "{name} = {v} is not a finite number"
            )));
        }
        let n = self.obstacles.len();
        self.obstacles
            .get_mut(index)
            .ok_or_else(|| SimError::Config(format!("no obstacle {index} (there are {n})")))
    }

    /// The filter's items follow the obstacles (the feasibility layer chooses its law afresh at
    /// the next period), and the observation is cast again.
    fn scene_changed(&mut self) -> Result<(), SimError> {
        let items = self
            .cfg
            .safety
            .barrier
            .items(&self.cfg.case, &self.obstacles);
        if let Some(f) = self.filter.feasibility.as_mut() {
            f.items.clone_from(&items);
            f.reset();
        }
        self.filter.rows.items = items;
        self.observe()
    }
}
