//! A picture of a whole [`Scene`] from a fixed camera beside the table, drawn by the wrist
//! camera's ray caster: what Gymnasium's `render_mode="rgb_array"` returns for a task
//! without a camera of its own (the pusher).

use crate::camera::{self, Camera, Object, Table};
use crate::env::scene::{Primitive, Scene};
use nalgebra::{Isometry3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use std::collections::HashMap;

/// Width of the picture, pixels.
pub const WIDTH: usize = 320;
/// Height of the picture, pixels.
pub const HEIGHT: usize = 240;

/// The table top z = 0 as drawn: a checker just above the top of the task's slab, so that
/// the slab's own top face (drawn plain) does not show through.
const TABLE: Table = Table {
    centre: [0.0, 0.0],
    half_extents: [1.0, 1.0],
    height: 1e-4,
    tile: 0.1,
    colors: [[0.72, 0.6, 0.45], [0.62, 0.5, 0.37]],
};

/// A camera pose at `eye` looking at `target`, the picture's rows running downward (the
/// camera convention of [`crate::camera`]: it looks along its +z, image x along +x, image y
/// along +y).
pub fn look_at(eye: Point3<f32>, target: Point3<f32>) -> Isometry3<f32> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The fixed camera and its buffers.
pub struct SceneView {
    camera: Camera,
    pose: Isometry3<f32>,
    rgb: Vec<u8>,
    mask: Vec<u8>,
    objects: Vec<Object>,
}

impl Default for SceneView {
    fn default() -> Self {
        Self::new()
    }
}

impl SceneView {
    /// A view of the pusher's workspace from the front right, above the table.
    pub fn new() -> Self {
        Self {
            camera: Camera::new(WIDTH, HEIGHT, 60f32.to_radians()),
            pose: look_at(
                Point3::new(0.55, -0.95, 0.75),
                Point3::new(-0.15, 0.05, 0.12),
            ),
            rgb: vec![0; 3 * WIDTH * HEIGHT],
            mask: vec![0; WIDTH * HEIGHT],
            objects: Vec::new(),
        }
    }

    /// Draws `scene`: RGB bytes, row-major, [`WIDTH`] × [`HEIGHT`]. Shapes in a frame the
    /// scene does not list are left out.
    pub fn render(&mut self, scene: &Scene) -> &[u8] {
        let pose = |position: [f32; 3], rotation: [f32; 4]| {
            let [x, y, z, w] = rotation;
            Isometry3::from_parts(
                Translation3::from(Vector3::from(position)),
                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            )
        };
        let frames: HashMap<&str, Isometry3<f32>> = scene
            .frames
            .iter()
            .map(|f| (f.name.as_str(), pose(f.position, f.rotation)))
            .collect();
        self.objects.clear();
        for s in &scene.shapes {
            let parent = match s.frame.as_str() {
                "world" => Isometry3::identity(),
                name => match frames.get(name) {
                    Some(p) => *p,
                    None => continue,
                },
            };
            let shape = match s.primitive {
                Primitive::Box(size) => camera::Shape::Cuboid(Vector3::from(size) * 0.5),
                Primitive::Sphere(d) => camera::Shape::Ellipsoid(Vector3::repeat(0.5 * d)),
                Primitive::Cylinder(d, h) => camera::Shape::Cylinder {
                    radius: 0.5 * d,
                    half_height: 0.5 * h,
                },
            };
            // Translucent markers (the goal) are drawn lighter, as if seen through.
            let [r, g, b, a] = s.color;
            let color = [r, g, b].map(|c| c * a + (1.0 - a) * 0.9);
            self.objects.push(Object {
                shape,
                pose: parent * pose(s.position, s.rotation),
                color,
                id: camera::id::ROBOT,
            });
        }
        self.camera.render(
            &self.pose,
            &TABLE,
            &self.objects,
            &mut self.rgb,
            &mut self.mask,
        );
        &self.rgb
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::scene::{Frame, Shape};

    #[test]
    fn the_camera_looks_at_its_target_with_rows_running_down() {
        let pose = look_at(Point3::new(1.0, 0.0, 1.0), Point3::origin());
        let forward = pose.rotation * Vector3::z();
        assert!((forward - Vector3::new(-1.0, 0.0, -1.0).normalize()).norm() < 1e-5);
        // Image y (down) points below the horizon, image x has no vertical part.
        assert!((pose.rotation * Vector3::y()).z < 0.0);
        assert!((pose.rotation * Vector3::x()).z.abs() < 1e-6);
    }

    #[test]
    fn a_box_in_a_frame_is_drawn_where_its_frame_puts_it() {
        let mut view = SceneView::new();
        let empty = view.render(&Scene::default()).to_vec();
        let scene = Scene {
            frames: vec![Frame {
                name: "object".into(),
                position: [-0.15, 0.05, 0.12],
                rotation: [0.0, 0.0, 0.0, 1.0],
            }],
            shapes: vec![Shape {
                frame: "object".into(),
                id: "object/0".into(),
                position: [0.0; 3],
                rotation: [0.0, 0.0, 0.0, 1.0],
                primitive: Primitive::Box([0.1; 3]),
                color: [1.0, 0.0, 0.0, 1.0],
            }],
            ..Scene::default()
        };
        let drawn = view.render(&scene).to_vec();
        // The box is at the camera's target: the centre pixel changed, and is red.
        let k = 3 * (HEIGHT / 2 * WIDTH + WIDTH / 2);
        assert_ne!(empty[k..k + 3], drawn[k..k + 3]);
        assert!(drawn[k] > 2 * drawn[k + 1].max(drawn[k + 2]));
        // A shape in a frame the scene does not have is left out.
        let orphan = Scene {
            frames: Vec::new(),
            ..scene
        };
        assert_eq!(view.render(&orphan), &empty[..]);
    }
}
