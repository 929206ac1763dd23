//! Which CPUs a process runs on. Control pins itself to config `control_loop.cpu`; the drivers,
//! `quadpipe-sim` and `quadpipe record` keep off that CPU by themselves
//! ([`keep_off_control_cpu`]), so that the control loop has its core whoever started them:
//! `quadpipe up`, systemd or a shell. The tools run beside a flight (`spy`, `inject`, `tune`)
//! do the same with the configuration their `--config` names, or the default one
//! ([`keep_tool_off_control_cpu`]).

use crate::config::{default_config_path, Config, ConfigError};
use crate::stderr_line;
use std::path::Path;

pub fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET on it is sound.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for cpu in cpus {
            libc::CPU_SET(*cpu, &mut set);
        }
        set
    }
}

/// The CPUs online (`/sys/devices/system/cpu/online`; where that cannot be read, CPU 0 up to
/// the number online). Not always 0..N: a CPU can be taken offline.
pub fn online_cpus() -> Vec<usize> {
    match std::fs::read_to_string("/sys/devices/system/cpu/online") {
        Ok(list) if !parse_cpu_list(&list).is_empty() => parse_cpu_list(&list),
        // SAFETY: sysconf has no preconditions.
        _ => (0..usize::try_from(unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }).unwrap_or(1).max(1)).collect(),
    }
}

/// A kernel CPU list ("0-3,8,10-11") as its CPUs; what does not parse is left out.
pub fn parse_cpu_list(list: &str) -> Vec<usize> {
    let mut cpus = Vec::new();
    for part in list.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    cpus.extend(a..=b.min(a + 4096));
                }
            }
            None => cpus.extend(part.parse::<usize>().ok()),
        }
    }
    cpus
}

/// CPUs as the kernel writes a list of them ("0-3,8"), from a sorted list.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        while i + 1 < cpus.len() && cpus[i + 1] == cpus[i] + 1 {
            i += 1;
        }
        parts.push(match cpus[i] == start {
            true => start.to_string(),
            false => format!("{start}-{}", cpus[i]),
        });
        i += 1;
    }
    parts.join(",")
}

/// The CPUs this thread may run on now (its affinity mask: a cgroup or `taskset` may have
/// narrowed it, so not simply 0..N).
pub fn cpus_allowed_now() -> Vec<usize> {
    // SAFETY: sched_getaffinity fills a cpu_set_t we own; CPU_ISSET reads it within its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&cpu| libc::CPU_ISSET(cpu, &set)).collect()
    }
}

/// The CPUs this thread may run on now, less `cpu`.
pub fn cpus_allowed_now_except(cpu: usize) -> Vec<usize> {
    cpus_allowed_now().into_iter().filter(|c| *c != cpu).collect()
}

/// Keeps every thread of this process (and every thread and child it starts later) on `cpus`.
/// Returns false when the system refused it.
pub fn confine_this_process(cpus: &[usize]) -> bool {
    let set = cpu_set(cpus);
    let tids: Vec<libc::pid_t> = std::fs::read_dir("/proc/self/task")
        .map(|dir| dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok()).collect())
        .unwrap_or_default();
    let mut ok = !tids.is_empty();
    for tid in tids {
        // SAFETY: sched_setaffinity reads a cpu_set_t we own; a tid that has exited just fails.
        ok &= unsafe { libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &set) } == 0;
    }
    ok
}

/// Keeps the calling thread on `cpus`. Returns false when the system refused it.
pub fn confine_this_thread(cpus: &[usize]) -> bool {
    let set = cpu_set(cpus);
    // SAFETY: sched_setaffinity (0: the calling thread) reads a cpu_set_t we own.
    unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 }
}

/// Where [`keep_off_control_cpu`] left this process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Placement {
    /// Now on these CPUs, none of them control's.
    Confined(Vec<usize>),
    /// Control's CPU was not among those this process may use: nothing to move.
    AlreadyOff,
    /// Control's CPU is the only one this process may use: it stays, and shares it.
    OnlyCpu,
}

/// Moves this process off CPU `control_cpu`, onto the others it may use. Err names the CPUs
/// when the system refused the move.
pub fn keep_off_control_cpu(control_cpu: usize) -> Result<Placement, String> {
    let allowed = cpus_allowed_now();
    if !allowed.contains(&control_cpu) {
        return Ok(Placement::AlreadyOff);
    }
    let others: Vec<usize> = allowed.into_iter().filter(|c| *c != control_cpu).collect();
    if others.is_empty() {
        return Ok(Placement::OnlyCpu);
    }
    if confine_this_process(&others) {
        Ok(Placement::Confined(others))
    } else {
        Err(format!("could not keep off control's CPU {control_cpu} (onto CPUs {others:?}): it may share the core"))
    }
}

/// [`keep_off_control_cpu`] for config `control_loop.cpu`, as a service starts (before its
/// threads, though threads already running are moved too); a refusal is a warning on stderr
/// and the service runs on.
pub fn keep_off_control_cpu_or_warn(name: &str, cfg: &Config) {
    if let Err(e) = keep_off_control_cpu(cfg.control_loop.cpu) {
        stderr_line!("{name}: warning: {e}");
    }
}

/// For a tool run beside a flight, which needs no configuration of its own: moves this process
/// off config `control_loop.cpu` of the system file `config`, or of the default one. A given
/// file that does not load is an error (a bad argument); the default one not loading is a
/// warning, and the tool runs where it is.
pub fn keep_tool_off_control_cpu(name: &str, config: Option<&Path>) -> Result<(), ConfigError> {
    let path = config.map_or_else(default_config_path, Path::to_path_buf);
    match Config::load(&path) {
        Ok(cfg) => keep_off_control_cpu_or_warn(name, &cfg),
        Err(e) if config.is_some() => return Err(e),
        Err(e) => stderr_line!("{name}: warning: cannot tell the control loop's CPU to keep off it: {e}"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kernel_cpu_list_reads_as_its_cpus_and_back() {
        assert_eq!(parse_cpu_list("0-3,8,10-11\n"), vec![0, 1, 2, 3, 8, 10, 11]);
        assert_eq!(parse_cpu_list("\n"), Vec::<usize>::new());
        assert_eq!(parse_cpu_list("(null)\n"), Vec::<usize>::new());
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 8, 10, 11]), "0-3,8,10-11");
        assert!(!online_cpus().is_empty());
    }

    #[test]
    fn a_cpu_this_thread_may_not_use_needs_no_move() {
        let beyond = libc::CPU_SETSIZE as usize - 1;
        assert!(!cpus_allowed_now().contains(&beyond));
        assert_eq!(keep_off_control_cpu(beyond), Ok(Placement::AlreadyOff));
    }
}
