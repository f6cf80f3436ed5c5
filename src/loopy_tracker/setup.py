from setuptools import find_packages, setup

package_name = 'loopy_tracker'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Loopy developers',
    maintainer_email='dev@loopy.invalid',
    description='Loopy tracker: frame-to-model tracking against the active neural point cloud submap.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'tracker_node = loopy_tracker.tracker_node:main',
            'loopy-offline = loopy_tracker.offline:main',
        ],
    },
)
