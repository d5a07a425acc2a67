use nalgebra::Vector3;
use shapeservo_sim::{ObjectKind, Scenario, World};
fn main() {
    let mut s = Scenario::default_for(ObjectKind::Loop); s.gripper.initial_position_m = [0.53, 0.0, 0.47];
    let w = World::new(&s).unwrap();
    for axis in 0..3 { for sign in [1.0, -1.0] {
        let mut e = Vector3::zeros(); e[axis] = sign * 1e-3;
        let mut a = w.clone(); let ra = a.step(e, 1.0).unwrap();
        let mut b = w.clone(); for _ in 0..8 { b.step(e / 8.0, 1.0).unwrap(); }
        let d = a.node_positions().iter().zip(b.node_positions()).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max);
        println!("axis {axis} sign {sign}: max diff {d:.3e} iters {} energy {} vs {}", ra.iterations, a.energy_j(), b.energy_j());
    }}
}
