from glob import glob

from setuptools import find_packages, setup

package_name = 'loopy_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={'loopy_msgs_py': ['config/*.xml', 'config/presets/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # so that `--params-file install/loopy_msgs_py/share/loopy_msgs_py/config/cpu.yaml` works
        ('share/' + package_name + '/config', sorted(glob('loopy_msgs_py/config/presets/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Loopy developers',
    maintainer_email='dev@loopy.invalid',
    description='Loopy graph contract: topics, QoS, DDS profile, message conversions, time sync; plus datasets, synthetic scenes, bag tools and evaluation.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'loopy-bag = loopy_msgs_py.bags.cli:main',
            'loopy-eval = loopy_msgs_py.evaluation.cli:main',
            'loopy-generate = loopy_msgs_py.synthetic.cli:main',
            'loopy-slam = loopy_msgs_py.launcher:main',
            'bag_player_node = loopy_msgs_py.bags.player_node:main',
            'bag_recorder_node = loopy_msgs_py.bags.recorder_node:main',
            'foxglove_bridge_node = loopy_msgs_py.foxglove_bridge:main'
        ],
    },
)
