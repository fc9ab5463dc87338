#!/usr/bin/env bash
# Creates what the `secure` profile needs (docs/SECURITY.md): a CA, one
# identity per service and operator, the governance document and each
# identity's permissions, signed; and per identity a Cyclone DDS config
# fragment that loads the DDS Security plugins Debian's Cyclone ships.
#
#   tools/security/pp_pki.sh --out DIR [--days N] [--domains MIN-MAX]
#       [--identity NAME:ROLE]... [--plugins DIR]
#
# ROLE (what the identity may publish):
#   camera_encoder  PatchFeatures, EncoderStatus, ServiceStatus
#   policy_trunk    ActionChunk, ServiceStatus
#   franka_bridge   RobotState, ServiceStatus, the simulated arm's commands
#   sim_world       CameraFrame, the simulated world's state, clock, episodes
#   teleop          ActionChunk, EpisodeEvent, ServiceStatus (pp_teleop)
#   sim_expert      ActionChunk, EpisodeEvent, ServiceStatus (the scripted expert)
#   recorder        ServiceStatus
#   operator        EmergencyStop, EncoderCommand, Goal, EpisodeCommand
#   observer        nothing; reads ServiceStatus, RobotState, EncoderStatus only
#   bench           the pp/bench/* topics of pp_dds_bench
#   none            nothing, reads nothing (an authenticated participant without rights)
# Every role but observer may read every topic. Default identities: the
# five services of a simulated cell, "operator" and "observer". Domains:
# MIN-MAX within 0-230 (default all; Cyclone's access control stops at 230).
#
# Writes DIR/ca/{identity_ca,permissions_ca}.{pem,key} (keep the keys off
# the robot hosts), DIR/governance.{xml,p7s}, and per identity DIR/NAME/
# {cert.pem,key.pem,permissions.xml,permissions.p7s,security.xml}. Give a
# service its identity with dds { security_config: "DIR/NAME/security.xml" }
# next to its cyclone_config (deploy/secure.deploy.pbtxt); tools take
# --cyclone "BASE.xml,DIR/NAME/security.xml". Needs openssl. Identities and
# the governance are written anew; existing CAs in DIR/ca are kept (so
# identities added later join the same system).
set -euo pipefail

OUT=""
DAYS=365
DOMAINS="0-230"
BASE=""
IDS=()
PLUGINS=/usr/lib/x86_64-linux-gnu/libddsc0debian
while [ $# -gt 0 ]; do
  case "$1" in
    --out) OUT="$2"; shift 2 ;;
    --days) DAYS="$2"; shift 2 ;;
    --domains) DOMAINS="$2"; shift 2 ;;
    --identity) IDS+=("$2"); shift 2 ;;
    --plugins) PLUGINS="$2"; shift 2 ;;
    -h|--help) sed -n '2,27p' "$0"; exit 0 ;;
    *) echo "pp_pki.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[ -n "$OUT" ] || { echo "pp_pki.sh: --out DIR is required" >&2; exit 2; }
command -v openssl >/dev/null || { echo "pp_pki.sh: openssl not found (apt-get install openssl)" >&2; exit 2; }
for lib in auth ac crypto; do
  [ -f "$PLUGINS/libdds_security_$lib.so" ] || { echo "pp_pki.sh: $PLUGINS/libdds_security_$lib.so not found (Debian: libddsc0debian; --plugins DIR)" >&2; exit 2; }
done
DMIN="${DOMAINS%-*}"; DMAX="${DOMAINS#*-}"
if ! [[ "$DMIN" =~ ^[0-9]+$ && "$DMAX" =~ ^[0-9]+$ ]] || [ "$DMIN" -gt "$DMAX" ] || [ "$DMAX" -gt 230 ]; then
  echo "pp_pki.sh: --domains '$DOMAINS': expected MIN-MAX with 0 <= MIN <= MAX <= 230" >&2; exit 2
fi
[ ${#IDS[@]} -eq 0 ] && IDS=(camera_encoder:camera_encoder policy_trunk:policy_trunk franka_bridge:franka_bridge
  sim_world:sim_world recorder:recorder operator:operator observer:observer)

topics_xml() { for t in "$@"; do printf '            <topic>%s</topic>\n' "$t"; done; }
publishes() {
  case "$1" in
    camera_encoder) echo "pp/patch_features pp/encoder_status pp/service_status" ;;
    policy_trunk) echo "pp/action_chunk pp/service_status" ;;
    franka_bridge) echo "pp/robot_state pp/service_status pp/sim/joint_command" ;;
    teleop|sim_expert) echo "pp/action_chunk pp/episode pp/service_status" ;;
    sim_world) echo "pp/camera_frame pp/camera_info pp/sim/robot_state pp/sim/world_state pp/clock pp/episode pp/service_status" ;;
    recorder) echo "pp/service_status" ;;
    operator) echo "pp/emergency_stop pp/encoder_command pp/goal pp/episode_command" ;;
    bench) echo "pp/bench/*" ;;
    observer|none) echo "" ;;
    *) echo "pp_pki.sh: unknown role '$1' (expected camera_encoder, policy_trunk, franka_bridge, sim_world, teleop, sim_expert, recorder, operator, observer, bench or none)" >&2; exit 2 ;;
  esac
}
subscribes() {
  case "$1" in
    observer) echo "pp/service_status pp/robot_state pp/encoder_status" ;;
    none) echo "" ;;
    *) echo "*" ;;
  esac
}

for spec in "${IDS[@]}"; do  # every name and role checked before anything is written
  name="${spec%%:*}"
  if ! [[ "$name" =~ ^[A-Za-z0-9_@-][A-Za-z0-9_.@-]{0,62}$ ]]; then
    echo "pp_pki.sh: identity name '$name': expected 1..63 of [A-Za-z0-9_.@-], not starting with '.'" >&2; exit 2
  fi
  publishes "${spec#*:}" >/dev/null || exit 2
done
mkdir -p "$OUT/ca"
OUT="$(cd "$OUT" && pwd)"
umask 077
SUBJ_ORG="PatchPolicy"
NOT_BEFORE="$(date -u +%Y-%m-%dT%H:%M:%S)"
NOT_AFTER="$(date -u -d "+$DAYS days" +%Y-%m-%dT%H:%M:%S)"

ca() {  # ca NAME: a self-signed EC P-256 CA
  openssl ecparam -name prime256v1 -genkey -noout -out "$OUT/ca/$1.key" 2>/dev/null
  openssl req -x509 -new -key "$OUT/ca/$1.key" -sha256 -days "$DAYS" -subj "/O=$SUBJ_ORG/CN=$1" \
    -out "$OUT/ca/$1.pem" 2>/dev/null
}
[ -f "$OUT/ca/identity_ca.pem" ] || ca identity_ca
[ -f "$OUT/ca/permissions_ca.pem" ] || ca permissions_ca

sign() {  # sign IN OUT: S/MIME-signed by the permissions CA, as DDS Security reads it
  openssl smime -sign -text -in "$1" -out "$2" -signer "$OUT/ca/permissions_ca.pem" \
    -inkey "$OUT/ca/permissions_ca.key"
}

cat > "$OUT/governance.xml" <<XML
<?xml version="1.0" encoding="UTF-8"?>
<!-- Patch Policy, secure profile (tools/security/pp_pki.sh): only
     authenticated participants join; discovery, liveliness and every topic's
     data are encrypted; reading and writing need a permission. -->
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains><id_range><min>$DMIN</min><max>$DMAX</max></id_range></domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>NONE</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
XML
sign "$OUT/governance.xml" "$OUT/governance.p7s"

for spec in "${IDS[@]}"; do
  name="${spec%%:*}"; role="${spec#*:}"
  pub="$(publishes "$role")" || exit 2
  sub="$(subscribes "$role")"
  d="$OUT/$name"; mkdir -p "$d"
  openssl ecparam -name prime256v1 -genkey -noout -out "$d/key.pem" 2>/dev/null
  openssl req -new -key "$d/key.pem" -subj "/O=$SUBJ_ORG/CN=$name" -out "$d/cert.csr" 2>/dev/null
  openssl x509 -req -in "$d/cert.csr" -CA "$OUT/ca/identity_ca.pem" -CAkey "$OUT/ca/identity_ca.key" \
    -CAcreateserial -days "$DAYS" -sha256 -out "$d/cert.pem" 2>/dev/null
  rm -f "$d/cert.csr"
  {
    cat <<XML
<?xml version="1.0" encoding="UTF-8"?>
<!-- Permissions of '$name' (role $role), tools/security/pp_pki.sh. -->
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name="$name">
      <subject_name>CN=$name,O=$SUBJ_ORG</subject_name>
      <validity><not_before>$NOT_BEFORE</not_before><not_after>$NOT_AFTER</not_after></validity>
XML
    if [ -n "$pub$sub" ]; then
      echo "      <allow_rule>"
      echo "        <domains><id_range><min>$DMIN</min><max>$DMAX</max></id_range></domains>"
      if [ -n "$pub" ]; then
        echo "        <publish>"; echo "          <topics>"; (set -f; topics_xml $pub); echo "          </topics>"
        echo "          <partitions><partition>*</partition></partitions>"; echo "        </publish>"
      fi
      if [ -n "$sub" ]; then
        echo "        <subscribe>"; echo "          <topics>"; (set -f; topics_xml $sub); echo "          </topics>"
        echo "          <partitions><partition>*</partition></partitions>"; echo "        </subscribe>"
      fi
      echo "      </allow_rule>"
    fi
    cat <<XML
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
XML
  } > "$d/permissions.xml"
  sign "$d/permissions.xml" "$d/permissions.p7s"
  cat > "$d/security.xml" <<XML
<?xml version="1.0" encoding="UTF-8"?>
<!-- DDS Security for '$name' (role $role). Use after the network profile:
     dds { cyclone_config: "..." security_config: "$d/security.xml" } -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <Security>
      <Authentication>
        <Library path="$PLUGINS/libdds_security_auth.so" initFunction="init_authentication" finalizeFunction="finalize_authentication"/>
        <IdentityCA>file:$OUT/ca/identity_ca.pem</IdentityCA>
        <IdentityCertificate>file:$d/cert.pem</IdentityCertificate>
        <PrivateKey>file:$d/key.pem</PrivateKey>
      </Authentication>
      <AccessControl>
        <Library path="$PLUGINS/libdds_security_ac.so" initFunction="init_access_control" finalizeFunction="finalize_access_control"/>
        <PermissionsCA>file:$OUT/ca/permissions_ca.pem</PermissionsCA>
        <Governance>file:$OUT/governance.p7s</Governance>
        <Permissions>file:$d/permissions.p7s</Permissions>
      </AccessControl>
      <Cryptographic>
        <Library path="$PLUGINS/libdds_security_crypto.so" initFunction="init_crypto" finalizeFunction="finalize_crypto"/>
      </Cryptographic>
    </Security>
  </Domain>
</CycloneDDS>
XML
  echo "pp_pki.sh: $name ($role): $d"
done
