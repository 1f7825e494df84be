//! Solve instances with the OpEn build of the flagship, in process.
//!
//!     open_driver INSTANCES.bin OUT.txt [REPEATS]
//!
//! INSTANCES.bin: little-endian i32 count, np, nz, then per instance np doubles
//! (parameter) and nz doubles (initial guess). Each instance is solved REPEATS
//! times (default 1) from the same initial guess; OUT.txt gets one line per
//! instance: index, exit status, outer and inner iterations, median wall time of
//! the call (ms), OpEn's own solve time (ms, median), ||F2||, cost, final penalty,
//! then the solution (nz numbers).
use std::io::Write;
use std::time::Instant;

fn rd_i32(b: &[u8], o: usize) -> usize {
    i32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]) as usize
}

fn rd_f64s(b: &[u8], o: usize, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[o + 8 * i..o + 8 * i + 8]);
            f64::from_le_bytes(a)
        })
        .collect()
}

fn median(v: &mut Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: {} INSTANCES.bin OUT.txt [REPEATS]", args[0]);
        std::process::exit(2);
    }
    let data = std::fs::read(&args[1]).expect("cannot read the instance file");
    let reps: usize = args.get(3).map(|s| s.parse().expect("REPEATS")).unwrap_or(1).max(1);
    let (count, np, nz) = (rd_i32(&data, 0), rd_i32(&data, 4), rd_i32(&data, 8));
    assert_eq!(np, uav_nav_open::UAV_NAV_OPEN_NUM_PARAMETERS);
    assert_eq!(nz, uav_nav_open::UAV_NAV_OPEN_NUM_DECISION_VARIABLES);
    let mut out = std::io::BufWriter::new(std::fs::File::create(&args[2]).expect("cannot write"));
    let mut cache = uav_nav_open::initialize_solver();
    let mut u = vec![0.0; nz];
    for i in 0..count {
        let off = 12 + i * 8 * (np + nz);
        let p = rd_f64s(&data, off, np);
        let z0 = rd_f64s(&data, off + 8 * np, nz);
        let mut walls = Vec::with_capacity(reps);
        let mut own = Vec::with_capacity(reps);
        let mut line = String::new();
        for _ in 0..reps {
            u.copy_from_slice(&z0);
            let t = Instant::now();
            let r = uav_nav_open::solve(&p, &mut cache, &mut u, &None, &None);
            let wall = t.elapsed().as_secs_f64() * 1e3;
            walls.push(wall);
            match r {
                Ok(s) => {
                    own.push(s.solve_time().as_secs_f64() * 1e3);
                    line = format!(
                        "{} {:?} {} {} WALL OWN {:e} {:e} {:e}",
                        i,
                        s.exit_status(),
                        s.num_outer_iterations(),
                        s.num_inner_iterations(),
                        s.f2_norm(),
                        s.cost(),
                        s.penalty()
                    );
                }
                Err(e) => {
                    own.push(f64::NAN);
                    line = format!("{} Error_{} 0 0 WALL OWN NaN NaN NaN", i, format!("{:?}", e).replace(' ', "_"));
                }
            }
        }
        let line = line
            .replace("WALL", &format!("{:e}", median(&mut walls)))
            .replace("OWN", &format!("{:e}", median(&mut own)));
        write!(out, "{}", line).unwrap();
        for x in &u {
            write!(out, " {:e}", x).unwrap();
        }
        writeln!(out).unwrap();
    }
}
