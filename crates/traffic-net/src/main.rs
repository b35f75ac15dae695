//! The `traffic-net` command line.

fn main() {
    eprintln!("traffic-net: no subcommands yet");
    std::process::exit(2);
}
