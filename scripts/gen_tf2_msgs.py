#!/usr/bin/env python3
"""Generate and install the Python message package tf2_msgs (TFMessage only) into a venv.

There is no tf2_msgs wheel, but the venv has the pip rosidl generators and the
runtime libraries of geometry_msgs. This script does what ament_cmake +
rosidl_generate_interfaces would do for the one-line definition
``geometry_msgs/TransformStamped[] transforms``, without CMake (the exported
cmake files of the wheels point at the wheel builder's Python include dir and
ament_cmake itself is not in the venv):

1. write TFMessage.idl (what rosidl_adapter makes of the .msg; the adapter
   needs catkin_pkg, which is not installed),
2. run the generators c, py and the typesupports c, introspection_c and
   fastrtps_c through rosidl_cli's API (its entry point lookup is made
   lenient: the wheels register every generator twice, egg-info and
   dist-info, which the strict lookup refuses),
3. compile the six shared libraries with the system cc/c++ against the venv's
   headers and libraries, with an rpath to the venv's lib directory,
4. install headers, libraries, the Python package and the ament index entries.

Usage: python scripts/gen_tf2_msgs.py [--venv DIR] [--force]
Run it with the venv's python and AMENT_PREFIX_PATH=<venv> (set by the script
for its children when missing). Idempotent: does nothing when
``tf2_msgs.msg.TFMessage`` already imports from the venv, unless --force.
"""

import argparse
import logging
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import tempfile

PACKAGE = 'tf2_msgs'
IDL = """\
// generated from rosidl_adapter/resource/msg.idl.em
// with input from tf2_msgs/msg/TFMessage.msg
// generated code does not contain a copyright notice

#include "geometry_msgs/msg/TransformStamped.idl"

module tf2_msgs {
  module msg {
    struct TFMessage {
      sequence<geometry_msgs::msg::TransformStamped> transforms;
    };
  };
};
"""
MSG = 'geometry_msgs/TransformStamped[] transforms\n'
TYPESUPPORTS = ('c', 'introspection_c', 'fastrtps_c')


def run(cmd):
    """Run a compiler command, echoing it briefly; raise on failure."""
    print('  ' + ' '.join(str(c) for c in cmd[:3]) + ' ...', flush=True)
    subprocess.run([str(c) for c in cmd], check=True)


def generate(src, out, venv):
    """Run the rosidl generators on the IDL; return the output directory."""
    import rosidl_cli.extensions as extensions
    strict_load = extensions.load_entry_points

    def lenient_load(group, *, strict=False, **kwargs):
        return strict_load(group, strict=False, **kwargs)

    extensions.load_entry_points = lenient_load
    logging.disable(logging.WARNING)  # the duplicate entry point warnings
    from rosidl_cli.command.generate.api import generate as rosidl_generate
    rosidl_generate(package_name=PACKAGE,
                    interface_files=['%s:msg/TFMessage.idl' % src],
                    include_paths=[str(venv / 'share')], output_path=out,
                    types=['c', 'py'], typesupports=list(TYPESUPPORTS))
    logging.disable(logging.NOTSET)


def build(out, build_dir, venv):
    """Compile the generated sources into shared libraries in build_dir/lib."""
    import numpy
    inc_root = build_dir / 'include' / PACKAGE
    pkg_inc = inc_root / PACKAGE
    for kind in ('c', 'introspection_c', 'fastrtps_c'):
        shutil.copytree(out / kind / 'msg', pkg_inc / 'msg', dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns('*.c', '*.cpp', '*.json'))
    lib = build_dir / 'lib'
    lib.mkdir(parents=True, exist_ok=True)
    vinc = venv / 'include'
    includes = ['-I%s' % inc_root]
    for dep in ('rosidl_runtime_c', 'rosidl_typesupport_interface', 'rcutils',
                'rosidl_typesupport_c', 'rosidl_typesupport_introspection_c',
                'rosidl_typesupport_fastrtps_c', 'rosidl_typesupport_fastrtps_cpp',
                'rosidl_runtime_cpp', 'rosidl_dynamic_typesupport', 'rmw', 'fastcdr',
                'geometry_msgs', 'std_msgs', 'builtin_interfaces', 'service_msgs',
                'type_description_interfaces', 'rcpputils'):
        for candidate in (vinc / dep, vinc):
            if candidate.is_dir():
                includes.append('-I%s' % candidate)
    includes.append('-I%s' % sysconfig.get_paths()['include'])
    includes.append('-I%s' % numpy.get_include())
    common = ['-shared', '-fPIC', '-O2', '-L%s' % (venv / 'lib'), '-L%s' % lib,
              '-Wl,-rpath,%s' % (venv / 'lib')]
    for libs_dir in (venv / 'lib').glob('python3*/site-packages/ros_*.libs'):
        common += ['-L%s' % libs_dir, '-Wl,-rpath,%s' % libs_dir]
    cc, cxx = os.environ.get('CC', 'cc'), os.environ.get('CXX', 'c++')

    def so(name):
        return lib / ('lib%s__%s.so' % (PACKAGE, name))

    c_detail = out / 'c' / 'msg' / 'detail'
    run([cc, *common, *includes, '-DROSIDL_GENERATOR_C_BUILDING_DLL_%s' % PACKAGE,
         c_detail / 'tf_message__functions.c', c_detail / 'tf_message__description.c',
         c_detail / 'tf_message__type_support.c', '-o', so('rosidl_generator_c'),
         '-lgeometry_msgs__rosidl_generator_c', '-lrosidl_runtime_c', '-lrcutils'])
    run([cc, *common, *includes,
         '-DROSIDL_TYPESUPPORT_INTROSPECTION_C_BUILDING_DLL_%s' % PACKAGE,
         out / 'introspection_c' / 'msg' / 'detail' / 'tf_message__type_support.c',
         '-o', so('rosidl_typesupport_introspection_c'),
         '-l%s__rosidl_generator_c' % PACKAGE,
         '-lgeometry_msgs__rosidl_typesupport_introspection_c',
         '-lrosidl_typesupport_introspection_c', '-lrosidl_runtime_c'])
    run([cxx, '-std=c++17', *common, *includes,
         '-DROSIDL_TYPESUPPORT_FASTRTPS_C_BUILDING_DLL_%s' % PACKAGE,
         out / 'fastrtps_c' / 'msg' / 'detail' / 'tf_message__type_support_c.cpp',
         '-o', so('rosidl_typesupport_fastrtps_c'), '-l%s__rosidl_generator_c' % PACKAGE,
         '-lgeometry_msgs__rosidl_typesupport_fastrtps_c',
         '-lgeometry_msgs__rosidl_generator_c', '-lrosidl_typesupport_fastrtps_c',
         '-lrosidl_typesupport_fastrtps_cpp', '-lfastcdr', '-lrmw', '-lrosidl_runtime_c'])
    run([cxx, '-std=c++17', *common, *includes,
         '-DROSIDL_TYPESUPPORT_C_BUILDING_DLL_%s' % PACKAGE,
         out / 'c' / 'msg' / 'tf_message__type_support.cpp', '-o', so('rosidl_typesupport_c'),
         '-l%s__rosidl_generator_c' % PACKAGE, '-lrosidl_typesupport_c',
         '-lrcpputils', '-lrcutils', '-lrosidl_runtime_c'])
    py = out / 'py'
    run([cc, *common, *includes, py / 'msg' / '_tf_message_s.c',
         '-o', so('rosidl_generator_py'), '-l%s__rosidl_generator_c' % PACKAGE,
         '-lgeometry_msgs__rosidl_generator_py', '-lgeometry_msgs__rosidl_generator_c',
         '-lrosidl_runtime_c', '-lrcutils'])
    for ts in TYPESUPPORTS:
        impl = 'rosidl_typesupport_%s' % ts
        run([cc, *common, *includes, py / ('_%s_s.ep.%s.c' % (PACKAGE, impl)),
             '-o', lib / ('%s_s__%s.so' % (PACKAGE, impl)),
             '-l%s__rosidl_generator_py' % PACKAGE, '-l%s__%s' % (PACKAGE, impl),
             '-l%s__rosidl_generator_c' % PACKAGE, '-lrosidl_runtime_c'])


def install(src, out, build_dir, venv):
    """Copy headers, libraries, the Python package and ament index entries into venv."""
    site = pathlib.Path(sysconfig.get_paths(vars={'base': str(venv),
                                                  'platbase': str(venv)})['purelib'])
    for so in (build_dir / 'lib').glob('lib%s__*.so' % PACKAGE):
        shutil.copy2(so, venv / 'lib' / so.name)
    shutil.copytree(build_dir / 'include' / PACKAGE, venv / 'include' / PACKAGE,
                    dirs_exist_ok=True)
    pkg = site / PACKAGE
    shutil.rmtree(pkg, ignore_errors=True)
    (pkg / 'msg').mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    for name in ('__init__.py', '_tf_message.py'):
        shutil.copy2(out / 'py' / 'msg' / name, pkg / 'msg' / name)
    for ext in (build_dir / 'lib').glob('%s_s__*.so' % PACKAGE):
        shutil.copy2(ext, pkg / ext.name)
    share = venv / 'share' / PACKAGE / 'msg'
    share.mkdir(parents=True, exist_ok=True)
    (share / 'TFMessage.msg').write_text(MSG)
    shutil.copy2(src / 'msg' / 'TFMessage.idl', share / 'TFMessage.idl')
    shutil.copy2(out / 'c' / 'msg' / 'TFMessage.json', share / 'TFMessage.json')
    index = venv / 'share' / 'ament_index' / 'resource_index'
    for resource, content in (('packages', ''), ('rosidl_interfaces', 'msg/TFMessage.idl\n'
                                                 'msg/TFMessage.msg\n'),
                              ('rosidl_runtime_packages', ''),
                              ('package_run_dependencies', 'geometry_msgs;builtin_interfaces;'
                               'rosidl_default_runtime')):
        (index / resource).mkdir(parents=True, exist_ok=True)
        (index / resource / PACKAGE).write_text(content)


def already_installed(venv):
    """Return True when the venv's python imports TFMessage already."""
    env = dict(os.environ, AMENT_PREFIX_PATH=os.environ.get('AMENT_PREFIX_PATH', str(venv)))
    probe = subprocess.run([str(venv / 'bin' / 'python'), '-c',
                            'from tf2_msgs.msg import TFMessage; TFMessage(transforms=[])'],
                           env=env, capture_output=True)
    return probe.returncode == 0


def main(argv=None):
    """Generate, build and install tf2_msgs into the venv."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--venv', default=sys.prefix, help='venv to install into')
    parser.add_argument('--force', action='store_true', help='rebuild even if installed')
    args = parser.parse_args(argv)
    venv = pathlib.Path(args.venv).resolve()
    os.environ.setdefault('AMENT_PREFIX_PATH', str(venv))
    if not args.force and already_installed(venv):
        print('tf2_msgs already importable in %s' % venv)
        return 0
    with tempfile.TemporaryDirectory(prefix='gen-tf2-msgs-') as tmp:
        tmp = pathlib.Path(tmp)
        src = tmp / 'src' / PACKAGE
        (src / 'msg').mkdir(parents=True)
        (src / 'msg' / 'TFMessage.idl').write_text(IDL)
        out = tmp / 'out'
        print('generating %s sources' % PACKAGE, flush=True)
        generate(src, out, venv)
        print('compiling', flush=True)
        build(out, tmp / 'build', venv)
        install(src, out, tmp / 'build', venv)
    if not already_installed(venv):
        print('installed, but `from tf2_msgs.msg import TFMessage` still fails',
              file=sys.stderr)
        return 1
    print('tf2_msgs installed into %s' % venv)
    return 0


if __name__ == '__main__':
    sys.exit(main())
