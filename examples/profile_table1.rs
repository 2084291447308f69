// Profiling aid: the Table I size run (4 sources, 4 steps, 1000 particles) in a loop.
use radloc::bench::scene::{Protocol, run, scene, trial_params};
use radloc::estimate::labeling::Method;
fn main() {
    let method = match std::env::args().nth(1).as_deref() {
        Some("paper") => Method::Paper,
        Some("naive") => Method::Naive,
        _ => Method::Refit,
    };
    let p = Protocol::table1();
    let (truth, readings) = scene(&p, 4, 4, 7).unwrap();
    let t = std::time::Instant::now();
    for _ in 0..50 {
        let params = trial_params(&p, &readings, 4, method);
        run(&p, &truth, &readings, params, 7);
    }
    println!("{:.2} ms/run", t.elapsed().as_secs_f64() * 1e3 / 50.0);
}
