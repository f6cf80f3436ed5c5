from setuptools import find_packages, setup

package_name = 'loopy_mapper'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'tests']),
    package_data={'loopy_mapper': ['weights/*.safetensors']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='Loopy developers',
    maintainer_email='dev@loopy.invalid',
    description='Loopy mapper: neural point cloud submaps, mapping, loop-closure corrections, fusion and meshing.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'mapper_node = loopy_mapper.mapper_node:main',
            'loopy-pretrain-decoder = loopy_mapper.pretrain:main',
        ],
    },
)
