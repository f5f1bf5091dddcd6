fn main() -> anyhow::Result<()> {
    let path = std::env::args().nth(1).unwrap_or_else(|| "configs/exp1.toml".into());
    let e = pliant_experiment::load(std::path::Path::new(&path))?;
    let r = pliant_experiment::run(&e, &pliant_experiment::Quiet)?;
    for c in &r.cases {
        println!("{} R={} delta={:.4} E1={:.3e} E10={:.3e} Elast={:.3e} Etrue_last={:.3e} rms1={:.3e} rmslast={:.3e} rb={} iters={}", c.name, c.r, c.delta_nm_per_rad, c.e[0], c.e.get(9).copied().unwrap_or(0.0), c.e.last().unwrap(), c.e_true.last().unwrap(), c.rms_feedback[0], c.rms_feedback.last().unwrap(), c.rolled_back.len(), c.iterations);
        for j in &c.joints { println!("  I={:.3e} (true {:.3e}) beta={:.3e} (true {:.3e}) Delta={:.3e}", j.model.inertia_kg_m2, j.true_inertia_kg_m2, j.model.damping_nms_per_rad, j.true_damping_nms_per_rad, j.model.holding_torque_nm); }
        let pts: Vec<String> = [0usize, 4, 9, 19, 49, 99, 149].iter().filter_map(|&k| c.e.get(k).map(|v| format!("{}:{:.2e}", k+1, v))).collect();
        println!("  {}", pts.join(" "));
    }
    for i in &r.impact { println!("{} peak {:.3} mean {:.3} dur {:.3} first {:?}", i.controller, i.peak_force_n, i.mean_force_n, i.contact_duration_s, i.first_contact_s); }
    println!("wall {:.3}s", r.wall_time_s);
    Ok(())
}
