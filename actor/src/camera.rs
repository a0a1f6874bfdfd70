//! The software wrist camera: a deterministic ray caster over analytic primitives — the
//! table (a textured plane patch), boxes, cylinders and ellipsoids (the target and the
//! robot's own links, read from rapier's colliders) — with Lambert shading, writing an RGB
//! image and, beside it, the id of the object every pixel sees (the exact target mask the
//! reward needs).
//!
//! Speed comes from doing little per pixel: the table is one plane test; every other object
//! is tested only inside the screen rectangle its bounding box projects to, so a frame
//! costs about one plane test per pixel plus the pixels of the few objects in view. All
//! arithmetic is f32 in a fixed order: the same scene gives the same bytes.
//!
//! Camera convention: the camera looks along its frame's +z; image x (columns, left to
//! right) runs along +x and image y (rows, top to bottom) along +y.

use nalgebra::{Isometry3, Point3, Vector3};

/// What a pixel sees.
pub mod id {
    /// Nothing: the background beyond the table.
    pub const BACKGROUND: u8 = 0;
    /// The table top.
    pub const TABLE: u8 = 1;
    /// The target.
    pub const TARGET: u8 = 2;
    /// A link of the robot.
    pub const ROBOT: u8 = 3;
}

/// An analytic shape, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Box with these half extents.
    Cuboid(Vector3<f32>),
    /// Cylinder along local z.
    Cylinder {
        /// Radius.
        radius: f32,
        /// Half of the height.
        half_height: f32,
    },
    /// Ellipsoid with these radii along x, y, z (a sphere when all are equal).
    Ellipsoid(Vector3<f32>),
}

impl Shape {
    /// Half extents of the shape's bounding box in its own frame.
    fn half_extents(&self) -> Vector3<f32> {
        match *self {
            Shape::Cuboid(h) => h,
            Shape::Cylinder {
                radius,
                half_height,
            } => Vector3::new(radius, radius, half_height),
            Shape::Ellipsoid(r) => r,
        }
    }

    /// The nearest ray parameter t > `near` where `o + t d` (local frame) enters the shape,
    /// and the outward normal there.
    fn intersect(
        &self,
        o: Vector3<f32>,
        d: Vector3<f32>,
        near: f32,
    ) -> Option<(f32, Vector3<f32>)> {
        match *self {
            Shape::Cuboid(h) => {
                let (mut t0, mut t1) = (near, f32::INFINITY);
                let mut normal = Vector3::zeros();
                for k in 0..3 {
                    if d[k].abs() < 1e-12 {
                        if o[k].abs() > h[k] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / d[k];
                    let (mut a, mut b) = ((-h[k] - o[k]) * inv, (h[k] - o[k]) * inv);
                    let mut sign = -1.0;
                    if a > b {
                        std::mem::swap(&mut a, &mut b);
                        sign = 1.0;
                    }
                    if a > t0 {
                        t0 = a;
                        normal = Vector3::zeros();
                        normal[k] = sign;
                    }
                    t1 = t1.min(b);
                    if t0 > t1 {
                        return None;
                    }
                }
                (normal != Vector3::zeros()).then_some((t0, normal))
            }
            Shape::Cylinder {
                radius,
                half_height,
            } => {
                let mut best: Option<(f32, Vector3<f32>)> = None;
                // The side.
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-12 {
                    let b = o.x * d.x + o.y * d.y;
                    let c = o.x * o.x + o.y * o.y - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > near && (o.z + t * d.z).abs() <= half_height {
                            let p = o + d * t;
                            best = Some((t, Vector3::new(p.x, p.y, 0.0) / radius));
                        }
                    }
                }
                // The caps.
                if d.z.abs() > 1e-12 {
                    for (z, n) in [(half_height, 1.0), (-half_height, -1.0)] {
                        let t = (z - o.z) / d.z;
                        if t > near && best.is_none_or(|(b, _)| t < b) {
                            let p = o + d * t;
                            if p.x * p.x + p.y * p.y <= radius * radius {
                                best = Some((t, Vector3::new(0.0, 0.0, n)));
                            }
                        }
                    }
                }
                best
            }
            Shape::Ellipsoid(r) => {
                let (os, ds) = (o.component_div(&r), d.component_div(&r));
                let a = ds.norm_squared();
                let b = os.dot(&ds);
                let c = os.norm_squared() - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t <= near {
                    return None;
                }
                let p = o + d * t;
                Some((t, p.component_div(&r.component_mul(&r)).normalize()))
            }
        }
    }
}

/// A shape placed in the world, with its colour and id.
#[derive(Debug, Clone, Copy)]
pub struct Object {
    /// The shape.
    pub shape: Shape,
    /// Its pose in the world.
    pub pose: Isometry3<f32>,
    /// Linear RGB in [0, 1].
    pub color: [f32; 3],
    /// What the mask records for it (see [`id`]).
    pub id: u8,
}

/// The table top: the plane z = `height`, a rectangle around `centre`, with a checker
/// texture of `tile` metres so that camera motion shows in the image.
#[derive(Debug, Clone, Copy)]
pub struct Table {
    /// Centre of the top, x and y, m.
    pub centre: [f32; 2],
    /// Half extents along x and y, m.
    pub half_extents: [f32; 2],
    /// Height of the top, m.
    pub height: f32,
    /// Side of a checker tile, m.
    pub tile: f32,
    /// The two tile colours.
    pub colors: [[f32; 3]; 2],
}

/// A pinhole camera of `width` × `height` pixels.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length, pixels.
    pub focal: f32,
    /// Ray direction through each pixel centre, camera frame, unit length, row-major.
    rays: Vec<Vector3<f32>>,
    /// Length of (x, y, 1) through each pixel centre.
    ray_norm: Vec<f32>,
    depth: Vec<f32>,
}

/// Colour of what lies beyond the table.
const BACKGROUND: [f32; 3] = [0.45, 0.5, 0.56];

/// Objects closer than this to the camera are not drawn, m.
const NEAR: f32 = 0.01;

/// Direction toward the light (world frame, from above and slightly in front).
fn light() -> Vector3<f32> {
    Vector3::new(0.3, -0.2, 1.0).normalize()
}

fn shade(color: [f32; 3], normal_world: Vector3<f32>, light: &Vector3<f32>) -> [f32; 3] {
    let lambert = normal_world.dot(light).max(0.0);
    let k = 0.35 + 0.65 * lambert;
    color.map(|c| c * k)
}

/// ⌊x⌋ for |x| < 2³¹ without a libm call (the x86-64 baseline has no rounding instruction).
#[inline]
fn floor_i64(x: f32) -> i64 {
    let t = x as i64;
    if (t as f32) > x { t - 1 } else { t }
}

/// A colour channel in [0, 1] as a byte, rounded.
#[inline]
fn to_byte(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

impl Camera {
    /// A camera with horizontal field of view `hfov_rad`.
    pub fn new(width: usize, height: usize, hfov_rad: f32) -> Self {
        assert!(width > 0 && height > 0 && hfov_rad > 0.0 && hfov_rad < std::f32::consts::PI);
        let focal = 0.5 * width as f32 / (0.5 * hfov_rad).tan();
        let (cx, cy) = (0.5 * width as f32, 0.5 * height as f32);
        let mut rays = Vec::with_capacity(width * height);
        let mut ray_norm = Vec::with_capacity(width * height);
        for v in 0..height {
            for u in 0..width {
                let x = (u as f32 + 0.5 - cx) / focal;
                let y = (v as f32 + 0.5 - cy) / focal;
                let r = Vector3::new(x, y, 1.0);
                ray_norm.push(r.norm());
                rays.push(r.normalize());
            }
        }
        Self {
            width,
            height,
            focal,
            rays,
            ray_norm,
            depth: vec![0.0; width * height],
        }
    }

    /// Renders the scene seen from `pose` (camera frame in the world) into `rgb`
    /// (`width × height × 3` bytes, row-major) and `mask` (`width × height` ids).
    pub fn render(
        &mut self,
        pose: &Isometry3<f32>,
        table: &Table,
        objects: &[Object],
        rgb: &mut [u8],
        mask: &mut [u8],
    ) {
        let n = self.width * self.height;
        assert!(rgb.len() == 3 * n && mask.len() == n, "buffer sizes");
        let rot = pose.rotation.to_rotation_matrix();
        let r = rot.matrix();
        let origin = pose.translation.vector;
        let light = light();
        let bytes = |c: [f32; 3]| c.map(to_byte);
        let background = bytes(BACKGROUND);
        // The table's normal is +z everywhere: its two tile colours are shaded once.
        let tiles = table.colors.map(|c| bytes(shade(c, Vector3::z(), &light)));
        let inv_tile = 1.0 / table.tile;
        let (fx, cx, cy) = (
            1.0 / self.focal,
            0.5 * self.width as f32,
            0.5 * self.height as f32,
        );

        // The table: per pixel, one plane test along the unnormalised ray
        // R (x, y, 1), stepped across each row by adding R's first column.
        let step = Vector3::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]) * fx;
        for v in 0..self.height {
            let y = (v as f32 + 0.5 - cy) * fx;
            let x0 = (0.5 - cx) * fx;
            let mut d = r * Vector3::new(x0, y, 1.0);
            for u in 0..self.width {
                let k = v * self.width + u;
                let mut hit = false;
                if d.z < -1e-6 {
                    let t = (table.height - origin.z) / d.z;
                    let px = origin.x + t * d.x - table.centre[0];
                    let py = origin.y + t * d.y - table.centre[1];
                    if px.abs() <= table.half_extents[0] && py.abs() <= table.half_extents[1] {
                        let tile = (floor_i64(px * inv_tile) + floor_i64(py * inv_tile)) & 1;
                        // Depth along the unit ray, comparable with the objects'.
                        self.depth[k] = t * self.ray_norm[k];
                        rgb[3 * k..3 * k + 3].copy_from_slice(&tiles[tile as usize]);
                        mask[k] = id::TABLE;
                        hit = true;
                    }
                }
                if !hit {
                    self.depth[k] = f32::INFINITY;
                    rgb[3 * k..3 * k + 3].copy_from_slice(&background);
                    mask[k] = id::BACKGROUND;
                }
                d += step;
            }
        }

        // Every other object, inside the rectangle its bounding box covers.
        let to_camera = pose.inverse();
        for obj in objects {
            let local = to_camera * obj.pose; // object frame → camera frame
            // The shape's bounding box in the camera frame, clipped by the near plane: the
            // rectangle its corners in front and its edges' crossings of the plane project
            // to (nothing when it is all behind the camera).
            let h = obj.shape.half_extents();
            let corners: [Point3<f32>; 8] = std::array::from_fn(|i| {
                local
                    * Point3::new(
                        if i & 1 == 0 { -h.x } else { h.x },
                        if i & 2 == 0 { -h.y } else { h.y },
                        if i & 4 == 0 { -h.z } else { h.z },
                    )
            });
            let (mut xl, mut xh, mut yl, mut yh) = (
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
            );
            let mut include = |p: Point3<f32>| {
                let z = p.z.max(NEAR);
                xl = xl.min(p.x / z);
                xh = xh.max(p.x / z);
                yl = yl.min(p.y / z);
                yh = yh.max(p.y / z);
            };
            for (i, &a) in corners.iter().enumerate() {
                if a.z > NEAR {
                    include(a);
                }
                for bit in [1, 2, 4] {
                    let j = i | bit;
                    if j == i {
                        continue;
                    }
                    let b = corners[j];
                    if (a.z > NEAR) != (b.z > NEAR) {
                        let t = (NEAR - a.z) / (b.z - a.z);
                        include(a + (b - a) * t);
                    }
                }
            }
            if xl > xh {
                continue; // behind the camera
            }
            let px = |x: f32, size: usize| x * self.focal + 0.5 * size as f32;
            let clamp = |p: f32, size: usize| p.floor().clamp(0.0, size as f32) as usize;
            let (u0, u1, v0, v1) = (
                clamp(px(xl, self.width), self.width),
                clamp(px(xh, self.width) + 1.0, self.width),
                clamp(px(yl, self.height), self.height),
                clamp(px(yh, self.height) + 1.0, self.height),
            );
            let inv = local.inverse(); // camera frame → object frame
            let o = inv.translation.vector; // the camera's origin in the object frame
            let r_inv = inv.rotation;
            let r_obj_world = obj.pose.rotation;
            for v in v0..v1 {
                for u in u0..u1 {
                    let k = v * self.width + u;
                    let d = r_inv * self.rays[k];
                    if let Some((t, normal)) = obj.shape.intersect(o, d, NEAR)
                        && t < self.depth[k]
                    {
                        self.depth[k] = t;
                        let c = bytes(shade(obj.color, r_obj_world * normal, &light));
                        rgb[3 * k..3 * k + 3].copy_from_slice(&c);
                        mask[k] = obj.id;
                    }
                }
            }
        }
    }

    /// The pixel a world point projects to (column, row), if in front of the camera.
    pub fn project(&self, pose: &Isometry3<f32>, p: Point3<f32>) -> Option<(f32, f32)> {
        let c = pose.inverse() * p;
        (c.z > NEAR).then(|| {
            (
                c.x / c.z * self.focal + 0.5 * self.width as f32,
                c.y / c.z * self.focal + 0.5 * self.height as f32,
            )
        })
    }
}

/// Eq. 5 of seed 000: R_target = 1/(w h) Σ over target pixels of (0.5 − |p_x|)(0.5 − |p_y|),
/// p_x, p_y ∈ [−0.5, 0.5] the pixel centre in normalised image coordinates: large when the
/// target is big and near the image centre, 0 when it is out of view.
pub fn target_reward(mask: &[u8], width: usize, height: usize) -> f32 {
    let mut sum = 0.0f64;
    for v in 0..height {
        let py = (v as f64 + 0.5) / height as f64 - 0.5;
        let row = &mask[v * width..(v + 1) * width];
        for (u, &m) in row.iter().enumerate() {
            if m == id::TARGET {
                let px = (u as f64 + 0.5) / width as f64 - 0.5;
                sum += (0.5 - px.abs()) * (0.5 - py.abs());
            }
        }
    }
    (sum / (width * height) as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn table() -> Table {
        Table {
            centre: [0.5, 0.0],
            half_extents: [0.5, 0.5],
            height: 0.0,
            tile: 0.1,
            colors: [[0.7, 0.6, 0.5], [0.6, 0.5, 0.4]],
        }
    }

    /// A camera 40 cm above (x, y), looking straight down.
    fn looking_down(x: f32, y: f32) -> Isometry3<f32> {
        Isometry3::from_parts(
            Translation3::new(x, y, 0.4),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI),
        )
    }

    fn bean_bag(x: f32, y: f32) -> Object {
        Object {
            shape: Shape::Ellipsoid(Vector3::new(0.05, 0.05, 0.02)),
            pose: Isometry3::translation(x, y, 0.02),
            color: [0.9, 0.1, 0.1],
            id: id::TARGET,
        }
    }

    fn render(pose: Isometry3<f32>, objects: &[Object]) -> (Vec<u8>, Vec<u8>) {
        let mut cam = Camera::new(160, 90, 70f32.to_radians());
        let (mut rgb, mut mask) = (vec![0; 160 * 90 * 3], vec![0; 160 * 90]);
        cam.render(&pose, &table(), objects, &mut rgb, &mut mask);
        (rgb, mask)
    }

    #[test]
    fn a_centred_target_scores_higher_than_one_at_the_edge_and_none_out_of_view() {
        let pose = looking_down(0.5, 0.0);
        let (_, centre) = render(pose, &[bean_bag(0.5, 0.0)]);
        let (_, edge) = render(pose, &[bean_bag(0.5 + 0.25, 0.0)]);
        let (_, away) = render(pose, &[bean_bag(0.5 + 1.0, 0.0)]);
        let r = |m: &[u8]| target_reward(m, 160, 90);
        assert!(
            r(&centre) > 2.0 * r(&edge) && r(&edge) > 0.0,
            "{} {}",
            r(&centre),
            r(&edge)
        );
        assert_eq!(r(&away), 0.0);
        // Closer is bigger: a camera 20 cm above sees more target pixels.
        let near = Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.2), pose.rotation);
        let (_, close) = render(near, &[bean_bag(0.5, 0.0)]);
        let count = |m: &[u8]| m.iter().filter(|&&x| x == id::TARGET).count();
        assert!(
            count(&close) > 3 * count(&centre),
            "{} vs {}",
            count(&close),
            count(&centre)
        );
    }

    #[test]
    fn the_target_appears_where_the_camera_projects_it() {
        let pose = looking_down(0.5, 0.0);
        let cam = Camera::new(160, 90, 70f32.to_radians());
        let bag = bean_bag(0.58, 0.05);
        let (_, mask) = render(pose, &[bag]);
        let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
        for v in 0..90 {
            for u in 0..160 {
                if mask[v * 160 + u] == id::TARGET {
                    su += u as f32 + 0.5;
                    sv += v as f32 + 0.5;
                    n += 1.0;
                }
            }
        }
        let top = Point3::new(0.58, 0.05, 0.02);
        let (pu, pv) = cam.project(&pose, top).unwrap();
        assert!(n > 50.0);
        assert!(
            (su / n - pu).abs() < 1.5 && (sv / n - pv).abs() < 1.5,
            "{} {} vs {pu} {pv}",
            su / n,
            sv / n
        );
    }

    #[test]
    fn rendering_is_deterministic_and_shades_the_table() {
        let pose = looking_down(0.5, 0.0);
        let link = Object {
            shape: Shape::Cylinder {
                radius: 0.03,
                half_height: 0.05,
            },
            pose: Isometry3::translation(0.45, -0.05, 0.1),
            color: [0.9, 0.9, 0.9],
            id: id::ROBOT,
        };
        let a = render(pose, &[bean_bag(0.5, 0.0), link]);
        let b = render(pose, &[bean_bag(0.5, 0.0), link]);
        assert_eq!(a, b);
        let (rgb, mask) = a;
        assert!(mask.contains(&id::ROBOT) && mask.contains(&id::TABLE));
        // The checker shows: more than one table colour.
        let mut colours: Vec<[u8; 3]> = (0..160 * 90)
            .filter(|&k| mask[k] == id::TABLE)
            .map(|k| [rgb[3 * k], rgb[3 * k + 1], rgb[3 * k + 2]])
            .collect();
        colours.sort();
        colours.dedup();
        assert!(colours.len() >= 2);
        // A box seen face-on covers the pixels it should.
        let cube = Object {
            shape: Shape::Cuboid(Vector3::new(0.05, 0.05, 0.05)),
            pose: Isometry3::translation(0.5, 0.0, 0.05),
            color: [0.2, 0.8, 0.2],
            id: id::ROBOT,
        };
        let (_, mask) = render(pose, &[cube]);
        let n = mask.iter().filter(|&&x| x == id::ROBOT).count() as f32;
        // Top face 10 × 10 cm at 30 cm: (0.1 / 0.3 × focal)² pixels.
        let focal = 80.0 / (35f32.to_radians()).tan();
        let expected = (0.1 / 0.3 * focal).powi(2);
        assert!((n - expected).abs() < 0.1 * expected, "{n} vs {expected}");
    }
}
