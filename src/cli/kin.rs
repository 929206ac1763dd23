//! `quadpipe kin ik X Y Z` and `quadpipe kin fk T1 T2 T3` (SPEC §9).

use super::{print_json, CliError, ConfigArg};
use nalgebra::Vector3;
use quadpipe_shared::kinematics::DeltaGeometry;
use quadpipe_shared::stdout_line;
use quadpipe_shared::values::Number;
use serde_json::json;

#[derive(clap::Args, Debug)]
pub struct KinArgs {
    #[command(subcommand)]
    query: KinQuery,
}

#[derive(clap::Subcommand, Debug)]
enum KinQuery {
    /// Joint angles (rad) that put the end effector at X Y Z (metres, arm base frame, z < 0); a
    /// point the arm cannot reach within its joint limits exits 1 saying `unreachable`.
    Ik {
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("metres"))]
        x: f64,
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("metres"))]
        y: f64,
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("metres"))]
        z: f64,
        #[command(flatten)]
        config: ConfigArg,
        /// Print `{"theta_rad": [t1, t2, t3]}`.
        #[arg(long)]
        json: bool,
    },
    /// End-effector position (metres, arm base frame) for joint angles T1 T2 T3 (rad); angles
    /// outside the arm's joint limits exit 1.
    Fk {
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("radians"))]
        t1: f64,
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("radians"))]
        t2: f64,
        #[arg(allow_negative_numbers = true, value_parser = Number::finite("radians"))]
        t3: f64,
        #[command(flatten)]
        config: ConfigArg,
        /// Print `{"position_m": [x, y, z]}`.
        #[arg(long)]
        json: bool,
    },
}

/// The arm cannot hold a joint outside its limits, so no position is reported for one (as `ik`
/// reports no angles for a point that needs one).
fn within_joint_limits(geometry: &DeltaGeometry, theta: [f64; 3]) -> Result<(), CliError> {
    let (min, max) = (geometry.joint_min_rad, geometry.joint_max_rad);
    match theta.iter().position(|t| !(min..=max).contains(t)) {
        Some(i) => Err(CliError::Failed(format!(
            "T{} = {} rad is outside the joint limits [{min:.4}, {max:.4}] rad ([{:.1}, {:.1}] deg, arm.joint_min_deg / joint_max_deg)",
            i + 1,
            theta[i],
            min.to_degrees(),
            max.to_degrees()
        ))),
        None => Ok(()),
    }
}

pub fn run(args: &KinArgs) -> Result<(), CliError> {
    match &args.query {
        KinQuery::Ik { x, y, z, config, json } => {
            let geometry = DeltaGeometry::from_config(&config.load(None)?.arm);
            let theta = geometry
                .ik(Vector3::new(*x, *y, *z))
                .map_err(|e| CliError::Failed(format!("({x}, {y}, {z}) is {e}")))?;
            if *json {
                print_json(&json!({ "theta_rad": theta }));
            } else {
                let deg = theta.map(f64::to_degrees);
                stdout_line!(
                    "theta = [{:.6}, {:.6}, {:.6}] rad = [{:.3}, {:.3}, {:.3}] deg",
                    theta[0],
                    theta[1],
                    theta[2],
                    deg[0],
                    deg[1],
                    deg[2]
                );
            }
        }
        KinQuery::Fk { t1, t2, t3, config, json } => {
            let geometry = DeltaGeometry::from_config(&config.load(None)?.arm);
            within_joint_limits(&geometry, [*t1, *t2, *t3])?;
            let p = geometry
                .fk([*t1, *t2, *t3])
                .map_err(|e| CliError::Failed(format!("no end-effector position for ({t1}, {t2}, {t3}) rad: {e}")))?;
            if *json {
                print_json(&json!({ "position_m": [p.x, p.y, p.z] }));
            } else {
                stdout_line!("position = [{:.6}, {:.6}, {:.6}] m", p.x, p.y, p.z);
            }
        }
    }
    Ok(())
}
