#!/usr/bin/env bash
# install.sh: install the flexlink lab deployment.
#
# This installs the three binaries, the flexlink and iceoryx2 configuration,
# the systemd units, a udev rule for /dev/cpu_dma_latency and the deployment
# README under an install root. With the root /, it also creates the system
# user and group `flexlink`.
#
# It is idempotent: a second run changes nothing and succeeds. Files under
# etc/ are treated like dpkg conffiles. A file that was edited locally is kept,
# and the new version is put next to it as FILE.dist. An unedited file from an
# earlier install is updated. To tell the two apart, the script keeps the
# version it last shipped below usr/local/share/flexlink/dist/.
#
# Run `deploy/install.sh --help` for the options. deploy/README.md explains
# the set-up.

set -euo pipefail

# Directories are created 0755 and files get their modes set explicitly,
# whatever the caller's umask is.
umask 022

readonly SERVICE_USER=flexlink
readonly SERVICE_HOME=/var/lib/flexlink
readonly BINARIES=(flexlinkd flexlink-plant flexlink)

script_dir=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo_dir=$(dirname "$script_dir")

usage() {
    cat <<EOF
Usage: deploy/install.sh [OPTIONS]

Install flexlink: binaries into PREFIX/usr/local/bin, configuration into
PREFIX/etc/flexlink, systemd units into PREFIX/etc/systemd/system and a udev
rule into PREFIX/etc/udev/rules.d. Running it again changes nothing. A locally
edited file under PREFIX/etc is kept, and the new version is installed as
FILE.dist beside it.

Options:
  --prefix DIR    install root (default: /). With any other root, the tree is
                  staged there (an image, a package, a test) and no user is
                  created unless --create-user is given.
  --bin-dir DIR   where the built binaries flexlinkd, flexlink-plant and
                  flexlink are (default: target/release in the repository,
                  $repo_dir/target/release). Build them with
                  cargo build --release --workspace
  --no-user       do not create the system user and group '$SERVICE_USER'
  --create-user   create them even though --prefix is not /, in
                  PREFIX/etc/passwd and PREFIX/etc/group (useradd --prefix)
  -h, --help      show this help and exit

Relative paths given to --prefix and --bin-dir are taken from the current
directory.
EOF
}

die() {
    printf 'install.sh: error: %s\n' "$*" >&2
    exit 1
}

note() {
    printf '  %s\n' "$*"
}

# --- options ---------------------------------------------------------------

prefix=/
bin_dir="$repo_dir/target/release"
user_mode=auto # auto: only for the root /; skip: --no-user; force: --create-user

while (($# > 0)); do
    case "$1" in
    --prefix)
        (($# >= 2)) || die "--prefix needs a directory"
        prefix=$2
        shift 2
        ;;
    --prefix=*)
        prefix=${1#--prefix=}
        shift
        ;;
    --bin-dir)
        (($# >= 2)) || die "--bin-dir needs a directory"
        bin_dir=$2
        shift 2
        ;;
    --bin-dir=*)
        bin_dir=${1#--bin-dir=}
        shift
        ;;
    --no-user)
        [[ $user_mode != force ]] || die "--no-user and --create-user contradict each other"
        user_mode=skip
        shift
        ;;
    --create-user)
        [[ $user_mode != skip ]] || die "--no-user and --create-user contradict each other"
        user_mode=force
        shift
        ;;
    -h | --help)
        usage
        exit 0
        ;;
    *)
        printf 'install.sh: error: unknown argument "%s"\n\n' "$1" >&2
        usage >&2
        exit 2
        ;;
    esac
done

[[ -n $prefix ]] || die "--prefix must not be empty"
[[ -n $bin_dir ]] || die "--bin-dir must not be empty"
# Absolute paths from here on. `realpath -m` does not need the prefix to exist
# yet.
prefix=$(realpath -m -- "$prefix")
bin_dir=$(realpath -m -- "$bin_dir")
# root is prepended to every absolute target path: "" for /, else the prefix.
if [[ $prefix == / ]]; then
    root=""
else
    root=$prefix
fi

# --- preconditions -----------------------------------------------------------

missing=()
for bin in "${BINARIES[@]}"; do
    if [[ ! -f $bin_dir/$bin || ! -x $bin_dir/$bin ]]; then
        missing+=("$bin")
    fi
done
if ((${#missing[@]} > 0)); then
    die "missing built binaries in $bin_dir: ${missing[*]}.
Build them first, in $repo_dir:
    cargo build --release --workspace
or point --bin-dir at the directory that holds them."
fi

for src in config/default.toml config/gains.toml config/gains-flexlink.toml deploy/iceoryx2.toml \
    deploy/flexlinkd.service deploy/flexlink-plant.service \
    deploy/60-flexlink-cpu-dma-latency.rules deploy/README.md; do
    [[ -f $repo_dir/$src ]] || die "repository file $repo_dir/$src is missing; run install.sh from a complete flexlink checkout"
done

if [[ -z $root && $(id -u) -ne 0 ]]; then
    die "installing into / needs root: run it with sudo, or stage the tree with --prefix DIR"
fi

# --- file helpers ------------------------------------------------------------

changed=0
kept_edits=()

# The octal mode of an existing file, e.g. 644.
file_mode() {
    stat -c '%a' -- "$1"
}

# Copy SRC to DEST with MODE, through a temporary file and a rename in the
# same directory. Readers never see a half-written file, and a running binary
# is replaced rather than overwritten (no "text file busy").
copy_atomic() {
    local mode=$1 src=$2 dest=$3 tmp
    mkdir -p -- "$(dirname -- "$dest")"
    tmp=$(mktemp -- "$dest.install.XXXXXX")
    cp -- "$src" "$tmp"
    chmod "$mode" -- "$tmp"
    mv -f -- "$tmp" "$dest"
}

# True when DEST exists with SRC's exact content and MODE.
same_file() {
    local mode=$1 src=$2 dest=$3
    [[ -f $dest ]] && cmp -s -- "$src" "$dest" && [[ $(file_mode "$dest") == "${mode#0}" ]]
}

# Install a file that is ours alone (binaries, docs), overwriting any other
# content.
install_plain() {
    local mode=$1 src=$2 dest=$root$3
    if same_file "$mode" "$src" "$dest"; then
        note "unchanged  $3"
    else
        copy_atomic "$mode" "$src" "$dest"
        note "installed  $3"
        changed=$((changed + 1))
    fi
}

# Install a configuration file, keeping local edits (dpkg conffile logic).
#   BASE = the copy this script installed last time, in usr/local/share/flexlink/dist.
#   DEST missing               -> install it.
#   DEST == new                -> nothing to do.
#   DEST == BASE (not edited)  -> update it to the new version.
#   otherwise (edited)         -> keep DEST, install the new one as DEST.dist.
install_conf() {
    local src=$1 rel=$2
    local dest=$root$rel
    local base=$root/usr/local/share/flexlink/dist$rel
    local dist=$dest.dist

    if [[ ! -e $dest ]]; then
        copy_atomic 0644 "$src" "$dest"
        note "installed  $rel"
        changed=$((changed + 1))
    elif cmp -s -- "$src" "$dest"; then
        note "unchanged  $rel"
        if [[ -e $dist ]]; then
            # The local file now equals what we ship; a leftover .dist is stale.
            rm -f -- "$dist"
            note "removed    $rel.dist (the installed file matches it now)"
            changed=$((changed + 1))
        fi
    elif [[ -f $base ]] && cmp -s -- "$base" "$dest"; then
        copy_atomic 0644 "$src" "$dest"
        note "updated    $rel (it was not edited locally)"
        changed=$((changed + 1))
    else
        if same_file 0644 "$src" "$dist"; then
            note "kept       $rel (edited locally); the shipped version is already in $rel.dist"
        else
            copy_atomic 0644 "$src" "$dist"
            note "kept       $rel (edited locally); installed the shipped version as $rel.dist"
            changed=$((changed + 1))
        fi
        kept_edits+=("$rel")
    fi

    # Remember what we shipped, so that the next run can tell "edited" from
    # "old version".
    if ! same_file 0644 "$src" "$base"; then
        copy_atomic 0644 "$src" "$base"
        changed=$((changed + 1))
    fi
}

# --- the service user --------------------------------------------------------

user_exists() {
    if [[ -z $root ]]; then
        getent passwd "$SERVICE_USER" >/dev/null
    else
        grep -q "^$SERVICE_USER:" "$root/etc/passwd" 2>/dev/null
    fi
}

group_exists() {
    if [[ -z $root ]]; then
        getent group "$SERVICE_USER" >/dev/null
    else
        grep -q "^$SERVICE_USER:" "$root/etc/group" 2>/dev/null
    fi
}

create_user() {
    local -a where=()
    if [[ -n $root ]]; then
        [[ -f $root/etc/passwd && -f $root/etc/group ]] ||
            die "--create-user with --prefix $prefix needs $prefix/etc/passwd and $prefix/etc/group"
        where=(--prefix "$root")
    fi
    command -v useradd >/dev/null || die "useradd not found (Debian package: passwd)"

    if group_exists; then
        note "exists     group $SERVICE_USER"
    else
        groupadd --system "${where[@]}" "$SERVICE_USER"
        note "created    group $SERVICE_USER"
        changed=$((changed + 1))
    fi
    if user_exists; then
        note "exists     user $SERVICE_USER"
    else
        # A system user: no login shell and no home directory on disk. Its
        # home is the StateDirectory= that systemd creates for flexlinkd.
        useradd --system --no-create-home --home-dir "$SERVICE_HOME" \
            --shell /usr/sbin/nologin --gid "$SERVICE_USER" \
            --comment "flexlink controller and plant" "${where[@]}" "$SERVICE_USER"
        note "created    user $SERVICE_USER (system user, no login)"
        changed=$((changed + 1))
    fi
}

# --- install -----------------------------------------------------------------

printf 'Installing flexlink into %s\n' "$prefix"

case $user_mode in
skip) note "skipped    user $SERVICE_USER (--no-user)" ;;
force) create_user ;;
auto)
    if [[ -z $root ]]; then
        create_user
    else
        note "skipped    user $SERVICE_USER (staged install; --create-user adds it to $prefix/etc/passwd)"
    fi
    ;;
esac

for bin in "${BINARIES[@]}"; do
    install_plain 0755 "$bin_dir/$bin" "/usr/local/bin/$bin"
done

install_conf "$repo_dir/config/default.toml" /etc/flexlink/default.toml
install_conf "$repo_dir/config/gains.toml" /etc/flexlink/gains.toml
install_conf "$repo_dir/config/gains-flexlink.toml" /etc/flexlink/gains-flexlink.toml
install_conf "$repo_dir/deploy/iceoryx2.toml" /etc/flexlink/iceoryx2.toml
install_conf "$repo_dir/deploy/flexlinkd.service" /etc/systemd/system/flexlinkd.service
install_conf "$repo_dir/deploy/flexlink-plant.service" /etc/systemd/system/flexlink-plant.service
install_conf "$repo_dir/deploy/60-flexlink-cpu-dma-latency.rules" \
    /etc/udev/rules.d/60-flexlink-cpu-dma-latency.rules
install_plain 0644 "$repo_dir/deploy/README.md" /usr/local/share/doc/flexlink/README.md

if ((changed == 0)); then
    printf 'Nothing to change: flexlink is installed and up to date in %s\n' "$prefix"
else
    printf '%d change(s) made in %s\n' "$changed" "$prefix"
fi

if ((${#kept_edits[@]} > 0)); then
    printf '\nLocally edited files were kept. Merge the shipped versions by hand:\n'
    for rel in "${kept_edits[@]}"; do
        note "diff -u $root$rel $root$rel.dist"
    done
fi

# --- what to do next -----------------------------------------------------------

if [[ -n $root ]]; then
    printf '\nThe tree is staged under %s. On the machine that boots it, as root:\n' "$prefix"
else
    printf '\nNext steps, as root:\n'
fi
cat <<'EOF'
  systemctl daemon-reload                   # load the new or changed units
  udevadm control --reload && udevadm trigger --action=add /sys/devices/virtual/misc/cpu_dma_latency
                                            # group flexlink may now write /dev/cpu_dma_latency
  systemctl enable --now flexlinkd.service  # start now and at boot; pulls in flexlink-plant.service
  systemctl status flexlinkd.service flexlink-plant.service
  # With a real driver instead of the simulator: systemctl mask flexlink-plant.service

Logs (the journal):
  journalctl -u flexlinkd.service -u flexlink-plant.service -f   # follow both
  journalctl -u flexlinkd.service -b                             # this boot only

Status, as the service user (iceoryx2 services are private to it):
  sudo -u flexlink /usr/local/bin/flexlink --iceoryx-config /etc/flexlink/iceoryx2.toml status

Tune the PC for the 10 kHz loop first (isolated core, rt.cpu, C-states):
  /usr/local/share/doc/flexlink/README.md
EOF
