//! Task boundaries: each floorplan is one continual-learning task; the first frame of a floorplan
//! not seen before closes the current task and opens the next (DESIGN section 1). Frames of a
//! past floorplan (a robot back in an earlier building) stay in that past task.

use planloc_protocol::FloorplanId;
use serde::{Deserialize, Serialize};

/// What one frame's floorplan means for the curriculum.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TaskEvent {
    /// The first task opened.
    Opened { task: FloorplanId },
    /// The frame belongs to the current task.
    Current,
    /// A new floorplan: `closed` becomes a past task (draw its memory buffer), `opened` is current.
    Boundary { closed: FloorplanId, opened: FloorplanId },
    /// The frame belongs to a past task.
    Past { task: FloorplanId },
}

/// The tasks in the order they began; the last is the current one.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Curriculum {
    tasks: Vec<FloorplanId>,
}

impl Curriculum {
    pub fn new() -> Self {
        Self::default()
    }

    /// The curriculum of tasks that began in this order (e.g. [`crate::DatasetStore::floorplans`]);
    /// repeats are ignored.
    pub fn from_order<'a>(floorplans: impl IntoIterator<Item = &'a FloorplanId>) -> Self {
        let mut curriculum = Self::new();
        for floorplan in floorplans {
            curriculum.observe(floorplan);
        }
        curriculum
    }

    /// Places a frame of `floorplan` in the curriculum.
    pub fn observe(&mut self, floorplan: &FloorplanId) -> TaskEvent {
        match self.tasks.last() {
            Some(current) if current == floorplan => TaskEvent::Current,
            _ if self.tasks.contains(floorplan) => TaskEvent::Past { task: floorplan.clone() },
            Some(current) => {
                let closed = current.clone();
                self.tasks.push(floorplan.clone());
                TaskEvent::Boundary { closed, opened: floorplan.clone() }
            }
            None => {
                self.tasks.push(floorplan.clone());
                TaskEvent::Opened { task: floorplan.clone() }
            }
        }
    }

    /// The task frames go to now.
    pub fn current(&self) -> Option<&FloorplanId> {
        self.tasks.last()
    }

    /// The closed tasks, oldest first: these are replayed from their memory buffers.
    pub fn past(&self) -> &[FloorplanId] {
        &self.tasks[..self.tasks.len().saturating_sub(1)]
    }

    /// All tasks, oldest first.
    pub fn tasks(&self) -> &[FloorplanId] {
        &self.tasks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_floorplan_closes_the_current_task_and_an_old_one_stays_past() {
        let (a, b, c) = (
            FloorplanId::from_mesh_bytes(b"a"),
            FloorplanId::from_mesh_bytes(b"b"),
            FloorplanId::from_mesh_bytes(b"c"),
        );
        let mut tasks = Curriculum::new();
        assert_eq!(tasks.observe(&a), TaskEvent::Opened { task: a.clone() });
        assert_eq!(tasks.observe(&a), TaskEvent::Current);
        assert_eq!(tasks.observe(&b), TaskEvent::Boundary { closed: a.clone(), opened: b.clone() });
        assert_eq!(tasks.observe(&a), TaskEvent::Past { task: a.clone() });
        assert_eq!(tasks.current(), Some(&b));
        assert_eq!(tasks.observe(&c), TaskEvent::Boundary { closed: b.clone(), opened: c.clone() });
        assert_eq!(tasks.past(), &[a.clone(), b.clone()]);
        assert_eq!(Curriculum::from_order([&a, &b, &a, &c]), tasks);
    }
}
